"""Accuracy of the branch choice, through the real pipeline (issue 4).

For a recording config and a (primary, stereo) camera pair, runs ``pipeline.run`` with
``cameras.views = [primary, stereo]`` (so "all-views" means the two views of the pair and the
two-view DLT is the fair baseline) and reports the median elbow and shoulder error (mm)
against the reference for
  (a) smallest closing residual per frame (streaming candidates),
  (b) the online Kalman tracker,
  (c) the offline pass: Viterbi + RTS smoother + refinement (the pipeline's final output),
  (d) the best candidate per frame (oracle, among the candidates the offline pass chose from),
  (e) the two-view triangulation of the same joints that minimises the reprojection error in
      pixels (``tracker.geometry.triangulation.triangulate`` on the pair: the strongest standard
      per-frame baseline),
  DLT: plain pixel DLT of the same joints (``triangulation.triangulate_dlt``; aniposelib's
      ``triangulate``), as a second baseline column,
plus the share of frames where (b) and (c) picked the oracle's candidate.

Run: .venv/bin/python benchmarks/accuracy.py [--quick]   (prints one JSON line)
     .venv/bin/python benchmarks/accuracy.py --markdown FILE   (the README tables from a saved line)
Real data: ../shared/data/pose2sim-balancing (12 ordered pairs, both measurement modes, and
primary mode with the bones the pair's all-views run measured, ``skeleton.known_bones``);
synthetic: tracker.synthetic narrow-baseline stereo sequences (keypoints only).
"""

from __future__ import annotations

import itertools
import json
import logging
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.geometry.triangulation import triangulate, triangulate_dlt  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import params, pipeline, summary  # noqa: E402

SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
REAL_CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
J = summary.ARM_JOINTS


def _oracle_index(cands, ref_t: np.ndarray) -> int:
    """Index of the candidate closest to the reference (median over the 4 arm joints), -1 if none."""
    if len(cands) == 0 or not np.all(np.isfinite(ref_t[J])):
        return -1
    e = np.nanmedian(np.linalg.norm(cands.joints[:, J] - ref_t[None, J], axis=-1), axis=1)
    return int(np.nanargmin(e)) if np.any(np.isfinite(e)) else -1


def _pick(cands_seq, idx) -> np.ndarray:
    out = np.full((len(cands_seq), 7, 3), np.nan)
    for t, (c, k) in enumerate(zip(cands_seq, idx)):
        if k >= 0:
            out[t] = c.joints[k]
    return out


def _med(est: np.ndarray, ref: np.ndarray) -> float:
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


def _coverage(est: np.ndarray) -> float:
    return float(np.mean(np.all(np.isfinite(est[:, J]), axis=(1, 2))))


def streaming_candidates(result, cfg) -> list:
    """The streaming pass's candidates, recomputed (the pipeline keeps only the offline ones)."""
    from tracker.choose.candidates import build_candidates, with_reprojection

    cams = cfg.load_cameras()
    views = tuple(cfg.views) or tuple(cams)
    cparams = params.candidate_params(cfg)
    score_idx = params.scoring_views(cfg, views)
    score_cams = [cams[views[i]] for i in score_idx]
    fwd = cams[cfg.cameras.primary].forward
    L_prev = cparams.typical_L()
    out = []
    for t, m in enumerate(result.measurements):
        c = with_reprojection(build_candidates(m, cparams, fwd, L_prior=L_prev), score_cams, m.uv_px[score_idx])
        out.append(c)
        L = result.chosen["L"][t]
        if np.isfinite(L):
            L_prev = float(L)
    return out


def _online_index(cands_seq, online: np.ndarray, tol_m: float = 0.005) -> list[int]:
    """Index of the online choice (T, 7, 3) in the recomputed streaming candidates: the candidate
    whose arm joints lie within ``tol_m`` of it (the online tracker builds its own candidates after
    its warm-up, with a narrowed L range and N re-placed, so branch labels and L need not match)."""
    out = []
    for c, est in zip(cands_seq, online):
        k = -1
        if len(c) and np.all(np.isfinite(est[J])):
            d = np.max(np.linalg.norm(c.joints[:, J] - est[None, J], axis=-1), axis=1)
            if np.nanmin(d) < tol_m:
                k = int(np.nanargmin(d))
        out.append(k)
    return out


def evaluate(cfg) -> dict:
    """All figures of one config (must have a reference)."""
    t0 = time.perf_counter()
    off = pipeline.run(cfg, sink=None, offline=True, images=False)
    t1 = time.perf_counter()
    T = len(off.frames)
    ref = summary.load_reference(cfg, T)
    cams = cfg.load_cameras()
    views = tuple(cfg.views) or tuple(cams)
    ip, is_ = views.index(cfg.cameras.primary), views.index(cfg.cameras.stereo)
    stream = streaming_candidates(off, cfg)
    b_idx = _online_index(stream, off.online)
    # (a) smallest residual per frame, among the streaming candidates
    a_idx = [int(np.argmin(c.residual)) if len(c) else -1 for c in stream]
    # (d) oracle among the offline candidates; oracle of the streaming ones for (b)'s agreement
    d_idx = [_oracle_index(c, ref[t]) for t, c in enumerate(off.candidates)]
    d_on = [_oracle_index(c, ref[t]) for t, c in enumerate(stream)]
    # (e) the reprojection-minimising triangulation of the pair's raw keypoints; plain pixel DLT
    pair = [cams[cfg.cameras.primary], cams[cfg.cameras.stereo]]
    uv_pair = np.stack([np.stack([m.uv_px[ip, J], m.uv_px[is_, J]]) for m in off.measurements], axis=1)
    tri = np.full((T, 7, 3), np.nan)
    dlt = np.full((T, 7, 3), np.nan)
    tri[:, J] = triangulate(pair, uv_pair)        # (2, T, 4, 2) -> (T, 4, 3)
    dlt[:, J] = triangulate_dlt(pair, uv_pair)
    has_ref = np.all(np.isfinite(ref[:, J]), axis=(1, 2))

    def agree(idx, oracle) -> float:
        ok = [(i == o) for i, o in zip(idx, oracle) if o >= 0]
        return float(np.mean(ok)) if ok else float("nan")

    res = {
        "a_smallest_residual": _med(_pick(stream, a_idx), ref),
        "b_online": _med(off.online, ref),
        "c_offline_final": _med(off.final, ref),
        "c_offline_choice": _med(off.offline, ref) if off.offline is not None else float("nan"),
        "d_oracle": _med(_pick(off.candidates, d_idx), ref),
        "e_reproj": _med(tri, ref),
        "dlt": _med(dlt, ref),
        "b_picks_oracle": agree(b_idx, d_on),
        "c_picks_oracle": agree(list(off.offline_index), d_idx),
        "coverage_b": _coverage(off.online[has_ref]),
        "coverage_c": _coverage(off.final[has_ref]),
        "L": off.L,
        "proportions_cm": summary._props(off.proportions),
        "frames": T,
        "time_s": round(t1 - t0, 2),
    }
    res["c_over_e"] = res["c_offline_final"] / res["e_reproj"]
    res["c_over_dlt"] = res["c_offline_final"] / res["dlt"]
    return res


def real_pair(primary: str, stereo: str, joints_mode: str, extra: tuple[str, ...] = ()) -> dict:
    cfg = load_config(REAL_CONFIG, [f"cameras.primary={primary}", f"cameras.stereo={stereo}",
                                    f'cameras.views=["{primary}", "{stereo}"]',
                                    f"measurements.joints={joints_mode}", *extra])
    return evaluate(cfg)


def known_bones_overrides(row: dict) -> tuple[str, ...]:
    """``--set`` overrides holding the bones an evaluated run measured (its proportions times L)."""
    b = {k: v * row["L"] for k, v in row["proportions_cm"].items()}
    return (f"skeleton.forearm_cm={b['forearm']:.3f}", f"skeleton.upper_arm_cm={b['upper_arm']:.3f}",
            f"skeleton.shoulder_width_cm={b['shoulder_width']:.3f}", "skeleton.known_bones=true")


def synthetic(joints_mode: str, seed: int = 0, frames: int = 120, baseline_m: float = 0.1,
              distance_m: float = 2.5, noise_px: float = 0.75) -> dict:
    """A narrow-baseline stereo sequence, arms gesturing toward and away from the cameras."""
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(baseline_m=baseline_m, distance_m=distance_m),
                        MotionSpec(frames=frames, fps=30.0, height_cm=175.0), pixel_noise_px=noise_px, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_recording(seq, Path(tmp) / "rec", images=False)
        names = seq.view_names
        cfg = load_config(path, [f"measurements.joints={joints_mode}", f"cameras.primary={names[0]}",
                                 f"cameras.stereo={names[1]}", f'cameras.views=["{names[0]}", "{names[1]}"]'])
        return evaluate(cfg)


def _machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _round(d):
    if isinstance(d, dict):
        return {k: _round(v) for k, v in d.items()}
    if isinstance(d, float):
        return round(d, 3)
    return d


_COLS = ("a_smallest_residual", "b_online", "c_offline_final", "d_oracle", "e_reproj", "dlt")


def markdown(out: dict) -> str:
    """The tables of benchmarks/README.md ("Accuracy") from one JSON line of :func:`main`."""
    lines = []
    for mode in ("primary", "all-views", "primary-known-bones"):
        block = out.get(f"real_{mode}")
        if not block:
            continue
        lines += [f"real {mode}: median (c)/(e) {block['median_c_over_e']:.3f}, max {block['max_c_over_e']:.3f}; "
                  f"(c)/DLT median {block['median_c_over_dlt']:.3f}, max {block['max_c_over_dlt']:.3f}; "
                  f"median (c) picks {100 * block['median_c_picks_oracle']:.0f}%", "",
                  "| pair | (a) | (b) | (c) | (d) | (e) | DLT | (c)/(e) | (c)/DLT | (b) picks | (c) picks | L |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for pair, r in block["pairs"].items():
            lines.append(f"| {pair} | " + " | ".join(f"{r[c]:.0f}" for c in _COLS)
                         + f" | {r['c_over_e']:.2f} | {r['c_over_dlt']:.2f} | {100 * r['b_picks_oracle']:.0f}% | "
                         f"{100 * r['c_picks_oracle']:.0f}% | {r['L']:.3f} |")
        lines.append("")
    lines += ["| mode | seed | (a) | (b) | (c) | (d) | (e) | DLT | (c)/(e) | (c)/DLT | (c) picks | L (true 0.972) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for mode, block in out["synthetic"].items():
        for seed, r in enumerate(block["seeds"]):
            lines.append(f"| {mode} | {seed} | " + " | ".join(f"{r[c]:.0f}" for c in _COLS)
                         + f" | {r['c_over_e']:.2f} | {r['c_over_dlt']:.2f} | {100 * r['c_picks_oracle']:.0f}% | "
                         f"{r['L']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if "--markdown" in argv:  # tables from a saved JSON line: --markdown FILE
        print(markdown(json.loads(Path(argv[argv.index("--markdown") + 1]).read_text())))
        return
    quick = "--quick" in argv
    out: dict = {"machine": _machine(), "date": time.strftime("%Y-%m-%d")}
    if SHARED.is_dir():
        pairs = [("cam_01", "cam_04")] if quick else list(itertools.permutations(CAMS, 2))
        for mode in ("primary", "all-views", "primary-known-bones"):
            if mode == "primary-known-bones":
                # the two-step workflow: the bones an all-views run of the pair measured, then one
                # view with them (``skeleton.known_bones``). Not the primary-mode premise:
                # the bones come from the second view of the same take.
                av = out["real_all-views"]["pairs"]
                rows = {f"{p}+{s}": real_pair(p, s, "primary", known_bones_overrides(av[f"{p}+{s}"])) for p, s in pairs}
            else:
                rows = {f"{p}+{s}": real_pair(p, s, mode) for p, s in pairs}
            ratios = np.array([r["c_over_e"] for r in rows.values()])
            out[f"real_{mode}"] = {
                "pairs": rows,
                "median_c_over_e": float(np.median(ratios)),
                "max_c_over_e": float(np.max(ratios)),
                "median_c_over_dlt": float(np.median([r["c_over_dlt"] for r in rows.values()])),
                "max_c_over_dlt": float(np.max([r["c_over_dlt"] for r in rows.values()])),
                "median_c_picks_oracle": float(np.median([r["c_picks_oracle"] for r in rows.values()])),
            }
    else:
        out["real"] = f"skipped: {SHARED} not found"
    syn = {}
    for mode in ("primary", "all-views"):
        rows = [synthetic(mode, seed=s) for s in ((0,) if quick else (0, 1, 2))]
        syn[mode] = {"seeds": rows, "median_c_over_e": float(np.median([r["c_over_e"] for r in rows])),
                     "median_c_over_dlt": float(np.median([r["c_over_dlt"] for r in rows]))}
    out["synthetic"] = syn
    print(json.dumps(_round(out)))


if __name__ == "__main__":
    main(sys.argv[1:])
