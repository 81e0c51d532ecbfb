"""Coverage of the offline pass against the online one, and why a frame is left empty (issue 12, part 5).

For each run, through ``tracker.run.pipeline.run`` (offline pass on), counts the frames with an
online estimate and with a final (exported) one, in two senses: *any* joint estimated, and all
four elbows and shoulders estimated (``accuracy.py``'s coverage, here over every frame). Where the
final estimate is missing while the online one exists, the first stage that lost it:

- ``no-stream-candidate``: the streaming pass had no candidate either (the online tracker coasted);
- ``narrowed-window``: the streaming pass had candidates, the offline pass's (rebuilt with the
  calibrated proportions in L +-6 % around the calibrated L, ``choose.body_model.L_WINDOW``) had none;
- ``viterbi``: the offline candidates exist and the Viterbi chose none;
- ``smoother``: chosen (or bridged), and the RTS smoother left it NaN (a long gap, or the joint
  not measured in the segment);
- ``refinement``: the smoothed frame existed and the refinement left it NaN.

"filled" counts the frames without a choice of their own, per flag of the export that says how
they were estimated (``fallback-wide``, ``bridged``, ``held``: ``tracker.choose.fill``; before
issue 12 part 5 there were no such flags, and the frames the smoother bridged were unflagged),
with the median error on them where the run has a reference (``c_<flag>`` in the JSON).

Runs: the shared recording (``configs/pose2sim-balancing.toml``) in primary and all-views, each of
the 12 ordered camera pairs with the pair's two views in both modes, the demo, and the
semi-real rigs of ``benchmarks/semireal.py`` in both modes.

Run: PYTHONPATH=. .venv/bin/python benchmarks/offline_coverage.py [--quick] [--only shared,demo,semireal]
     (one JSON line; about 2 min on the 2-core machine, --quick: 1 pair, 4 rigs)
     .venv/bin/python benchmarks/offline_coverage.py --markdown FILE   (the table of every run from a saved line)
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_common import machine, markdown_asked, round_floats  # noqa: E402

import tracker.run.offline as offline_mod  # noqa: E402
from tracker.choose.fill import FLAG_BRIDGED, FLAG_FALLBACK_WIDE, FLAG_HELD  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402

SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
REAL_CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
J = summary.ARM_JOINTS
REASONS = ("no-stream-candidate", "narrowed-window", "viterbi", "smoother", "refinement")
FALLBACK_FLAGS = (FLAG_FALLBACK_WIDE, FLAG_BRIDGED, FLAG_HELD)


class _Capture:
    """Wraps the offline pass's entry and its smoother to keep what the result does not hold:
    the streaming candidates and the smoothed track before refinement."""

    def __init__(self) -> None:
        self.stream_counts: list[int] | None = None
        self.smoothed: list[np.ndarray] = []

    def __enter__(self):
        self._run, self._smooth = pipeline.run_offline, offline_mod.smooth_track

        def run_offline(meas, cands, *a, **k):
            self.stream_counts = [len(c) for c in cands]
            return self._run(meas, cands, *a, **k)

        def smooth_track(*a, **k):
            out = self._smooth(*a, **k)
            self.smoothed.append(out)
            return out

        pipeline.run_offline, offline_mod.smooth_track = run_offline, smooth_track
        return self

    def __exit__(self, *exc) -> None:
        pipeline.run_offline, offline_mod.smooth_track = self._run, self._smooth


def _any(est: np.ndarray) -> np.ndarray:
    return np.isfinite(est).any(axis=(1, 2))


def _arm(est: np.ndarray) -> np.ndarray:
    return np.isfinite(est[:, J]).all(axis=(1, 2))


def evaluate(cfg) -> dict:
    """One run's coverage figures and the reasons of its lost frames."""
    t0 = time.perf_counter()
    with _Capture() as cap:
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
    T = len(res.frames)
    on, fin = _any(res.online), _any(res.final)
    lost = np.flatnonzero(on & ~fin)
    n_off = [len(c) for c in res.candidates]
    idx = np.asarray(res.offline_index)
    smoothed = cap.smoothed[-1] if cap.smoothed else np.full((T, 7, 3), np.nan)
    reasons = dict.fromkeys(REASONS, 0)
    for t in lost:
        if cap.stream_counts[t] == 0 and n_off[t] == 0 and not np.isfinite(smoothed[t]).any():
            r = "no-stream-candidate"
        elif n_off[t] == 0 and not np.isfinite(smoothed[t]).any():
            r = "narrowed-window"
        elif idx[t] < 0 and not np.isfinite(smoothed[t]).any():
            r = "viterbi"
        elif not np.isfinite(smoothed[t]).any():
            r = "smoother"
        else:
            r = "refinement"
        reasons[r] += 1
    flags = {f: int(sum(f in fl for fl in res.flags)) for f in FALLBACK_FLAGS}
    ref = summary.load_reference(cfg, T)
    med = {}
    if ref is not None:
        for k, est in (("b_online", res.online), ("c_final", res.final)):
            e = summary.arm_errors_mm(est, ref)
            med[k] = float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan")
        e = summary.arm_errors_mm(res.final, ref)
        for f in FALLBACK_FLAGS:
            rows = [t for t, fl in enumerate(res.flags) if f in fl]
            if rows and np.isfinite(e[rows]).any():
                med[f"c_{f}"] = float(np.nanmedian(e[rows]))
    return {"frames": T, "online_any": int(on.sum()), "final_any": int(fin.sum()),
            "online_arm": int(_arm(res.online).sum()), "final_arm": int(_arm(res.final).sum()),
            "lost_any": int(len(lost)), "lost_arm": int(np.sum(_arm(res.online) & ~_arm(res.final))),
            "reasons": reasons, "fallback": flags, "L": float(res.L), **med,
            "time_s": round(time.perf_counter() - t0, 1)}


def shared_runs(quick: bool) -> dict:
    out = {}
    for mode in ("primary", "all-views"):
        out[f"shared {mode}"] = evaluate(load_config(REAL_CONFIG, [f"measurements.joints={mode}"]))
    pairs = [("cam_01", "cam_04")] if quick else list(itertools.permutations(CAMS, 2))
    for mode in ("primary", "all-views"):
        for p, s in pairs:
            cfg = load_config(REAL_CONFIG, [f"cameras.primary={p}", f"cameras.stereo={s}",
                                            f'cameras.views=["{p}", "{s}"]', f"measurements.joints={mode}"])
            out[f"{p}+{s} {mode}"] = evaluate(cfg)
    return out


def demo_run(tmp: Path) -> dict:
    from tracker.run.demo import make_demo

    return {"demo": evaluate(load_config(make_demo(tmp / "demo", 120, images=True)))}


def semireal_runs(tmp: Path, quick: bool) -> dict:
    from semireal import SOURCE, build, rigs

    from tracker.synthetic.semireal import load_source

    source = load_source(SOURCE)
    out = {}
    for seed, rig in rigs(quick):
        cfg_path, _ = build(rig, source, tmp, seed)
        for mode in ("all-views", "primary"):
            out[f"semireal {rig.label} {mode}"] = evaluate(load_config(cfg_path, [f"measurements.joints={mode}"]))
    return out


def markdown(out: dict) -> str:
    lines = [f"Measured {out['date']} on {out['machine']}.", "",
             "| run | frames | online (any / arm) | final (any / arm) | lost (any / arm) | why lost | filled "
             "| (b) mm | (c) mm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in out["runs"].items():
        why = ", ".join(f"{k} {v}" for k, v in r["reasons"].items() if v) or "-"
        fill = ", ".join(f"{k} {v}" for k, v in r["fallback"].items() if v) or "-"
        lines.append(f"| {name} | {r['frames']} | {r['online_any']} / {r['online_arm']} | {r['final_any']} / "
                     f"{r['final_arm']} | {r['lost_any']} / {r['lost_arm']} | {why} | {fill} "
                     f"| {r.get('b_online', float('nan')):.0f} | {r.get('c_final', float('nan')):.0f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if markdown_asked(argv, markdown):
        return
    logging.basicConfig(level=logging.ERROR)
    quick = "--quick" in argv
    only = set(argv[argv.index("--only") + 1].split(",")) if "--only" in argv else {"shared", "demo", "semireal"}
    out: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        if "shared" in only and SHARED.is_dir():
            out["runs"].update(shared_runs(quick))
        if "demo" in only:
            out["runs"].update(demo_run(Path(tmp)))
        if "semireal" in only and SHARED.is_dir():
            out["runs"].update(semireal_runs(Path(tmp), quick))
    print(json.dumps(round_floats(out)))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
