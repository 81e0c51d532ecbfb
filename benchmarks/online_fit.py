"""The online sliding-window fit (``experimental.online_fit``, ``choose.sequence_fit.OnlineFit``) on the semi-real rigs.

Per rig of ``benchmarks/semireal.py`` (same rigs and seeds) and mode, ``pipeline.run`` twice:
``experimental.online_fit=off`` (before) and the product setting (``auto``, or ``on`` with ``--force``),
both with the offline pass. Reports (b) and (c) as median elbow and shoulder error in mm
(``summary.arm_errors_mm``), (b)/(c), and the tracking stage's ms per frame (``timings["track"]``).
With ``--variants 'W:I;W:I:A'`` each rig's "before" online track is also replayed through
:class:`tracker.choose.sequence_fit.OnlineFit` with window W, I iterations and smoothness gain A
(default 1: ``run.fit_setup.FIT_ACCEL_GAIN``), timed per frame (the fit alone), without re-running
the tracker: the fit does not feed back into the filter, so the replay is what the stream computes
(up to the warm-up's bone settings, inert in all-views).

Run: PYTHONPATH=. .venv/bin/python benchmarks/online_fit.py [--rigs 0,3,7] [--modes all-views,primary]
     [--force] [--variants '25:3;15:2'] [--real]    (one JSON line)
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_common import REAL_CONFIG, SHARED, machine, round_floats  # noqa: E402
from semireal import rigs  # noqa: E402

from tracker.choose.sequence_fit import OnlineFit  # noqa: E402
from tracker.choose.online_refine import ONLINE_BONE_REL_STD, BoneLengths  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import fit_setup  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402
from tracker.run.params import make_params  # noqa: E402
from tracker.synthetic.semireal import load_source, make_semireal, write_semireal  # noqa: E402

CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")


def _med(est: np.ndarray, ref: np.ndarray) -> float:
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan")


def replay(res, cfg, window: int, iters: int, accel_gain: float, bones: float = 0.0) -> tuple[np.ndarray, float]:
    """The online track of ``res`` through an OnlineFit: (T, 7, 3) and the fit's ms per frame."""
    rec = pipeline.open_recording(cfg, images=False, recorded=False)
    params = make_params(cfg, rec.cameras, rec.views)
    rec.close()
    cams, vidx = fit_setup.fit_views(params)
    s = fit_setup.fit_settings(params, res.L if np.isfinite(res.L) else 1.0, res.proportions, res.online[:30])
    s = replace(s, accel_std_m=s.accel_std_m * accel_gain)
    fit = OnlineFit(cams, s, params.primary, window=window, iters=iters)
    out = np.full_like(res.online, np.nan)
    learned = BoneLengths(params.primary.center)
    for t in range(30):       # the warm-up's (its look-ahead, as in the stream)
        if 0 <= res.online_index[t] < len(res.candidates[t]):
            learned.add(res.candidates[t].joints[res.online_index[t]])
    t0 = time.perf_counter()
    for t, m in enumerate(res.measurements):
        if "reinit" in res.flags[t] or "lost" in res.flags[t]:
            fit.reset()
        z, zs = fit_setup.frame_depths(m, params)
        b = learned.lengths() if bones > 0 else None
        bs = bones * float(np.nanmean(b)) if b is not None and np.isfinite(b).any() else None
        out[t] = fit.step(res.online[t], m.uv_px[vidx], z, zs, b, bs)
        if t >= 30 and 0 <= res.online_index[t] < len(res.candidates[t]):   # about the stream's
            learned.add(res.candidates[t].joints[res.online_index[t]])
    return out, 1000.0 * (time.perf_counter() - t0) / max(len(res.measurements), 1)


def _one(cfg_path: Path, overrides: list[str], ref, product: str, variants) -> dict:
    row = {}
    for key, val in (("before", "off"), ("after", product)):
        cfg = load_config(cfg_path, overrides + [f"experimental.online_fit={val}"])
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
        r = ref if ref is not None else summary.load_reference(cfg, len(res.frames))
        n = max(len(res.frames), 1)
        b, c = _med(res.online, r), _med(res.final, r)
        row[key] = {"b": b, "c": c, "b_over_c": b / c, "track_ms": 1000.0 * res.timings_s.get("track", 0.0) / n}
        if key == "before":
            for w, i, a, bo in variants:
                est, ms = replay(res, cfg, w, i, a, bo)
                row[f"{w}:{i}:{a:g}:{bo:g}"] = {"b": _med(est, r), "b_over_c": _med(est, r) / c, "fit_ms": ms}
    return row


def main(argv: list[str]) -> None:
    logging.disable(logging.WARNING)

    def opt(name, default):
        return argv[argv.index(name) + 1] if name in argv else default

    modes = opt("--modes", "all-views,primary").split(",")
    product = "on" if "--force" in argv else "auto"
    variants = []
    for v in filter(None, opt("--variants", "").split(";")):
        p = v.split(":")
        variants.append((int(p[0]), int(p[1]), float(p[2]) if len(p) > 2 else 1.0,
                         float(p[3]) if len(p) > 3 else ONLINE_BONE_REL_STD))
    chosen = rigs(False)
    if "--rigs" in argv:
        keep = {int(x) for x in opt("--rigs", "").split(",")}
        chosen = [(s, r) for s, r in chosen if s in keep]
    out = {"machine": machine(), "date": "2026-12-16", "product": product, "semireal": []}
    source = load_source(ROOT / "configs" / "pose2sim-balancing.toml")
    with tempfile.TemporaryDirectory() as tmp:
        for seed, rig in chosen:
            rec = make_semireal(source, rig, seed=seed)
            path = write_semireal(rec, Path(tmp) / rig.label, name=f"sr{seed}")
            row = {"rig": rig.label}
            for mode in modes:
                row[mode] = _one(path, [f"measurements.joints={mode}"], rec.joints, product, variants)
            out["semireal"].append(row)
            print(json.dumps(round_floats(row)), file=sys.stderr, flush=True)
    if "--real" in argv and SHARED.exists():
        out["real"] = []
        for a in CAMS:
            for b in CAMS:
                if a == b:
                    continue
                row = {"pair": f"{a}+{b}"}
                for mode in modes:
                    row[mode] = _one(REAL_CONFIG, [f"cameras.primary={a}", f"cameras.stereo={b}",
                                                   f'cameras.views=["{a}", "{b}"]', f"measurements.joints={mode}"],
                                     None, product, [])
                out["real"].append(row)
                print(json.dumps(round_floats(row)), file=sys.stderr, flush=True)
    for key in ("semireal", "real"):
        for mode in modes:
            rows = out.get(key) or []
            if not rows:
                continue
            cols = [k for k in rows[0][mode] if k not in ("before",)]
            out[f"{key}_{mode}_median_b_over_c"] = {
                k: float(np.median([r[mode][k]["b_over_c"] for r in rows])) for k in ["before"] + cols}
    print(json.dumps(round_floats(out)))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
