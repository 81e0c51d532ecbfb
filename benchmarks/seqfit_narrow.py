"""All-views on narrow rigs with correlated errors (issue 12): the scale prior and the sequence fit's bone term.

For each variant (``experimental.refine`` and ``tracker.run.offline``'s FIT_* constants, named as in
``benchmarks/sequence_fit.py``'s ``parse``), runs the pipeline in all-views on
- the 12 semi-real rigs of ``benchmarks/semireal.py`` (10 parallel, 2 wide; default generator),
- ``benchmarks/accuracy.py``'s synthetic narrow stereo with realistic errors, seeds 0-2 (and
  with 0.75 px Gaussian noise, seed 0, as a guard),
and prints one JSON line: per recording (c) the final error (mm, elbows and shoulders), (e) the
reprojection-minimising triangulation of the pair (as ``accuracy.py``), (c)/(e) and the offline L;
per group the median and max of (c)/(e). The recordings are written once; every variant runs on
the same files, alternating, so the ratios between variants are what to read.

Run: PYTHONPATH=. .venv/bin/python benchmarks/seqfit_narrow.py [--variants 'auto;seq:bone=1/lprior=1']
     [--only semireal,synthetic] [--rigs 0,6,7]
"""

from __future__ import annotations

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

import figures  # noqa: E402
import semireal  # noqa: E402
from sequence_fit import offline_constants, parse  # noqa: E402

from tracker.geometry.triangulation import triangulate  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402

J = [1, 2, 3, 4]     # elbows and shoulders


def _synthetic_recording(folder: Path, seed: int, errors: str) -> Path:
    """accuracy.py's synthetic narrow stereo (10 cm at 2.5 m), written into folder: its config path."""
    from tracker.synthetic.detector_errors import DetectorErrors
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    det = {"realistic": DetectorErrors(), "realistic-whole": DetectorErrors(shared_bias=False)}.get(errors)
    seq = make_sequence(RigSpec(baseline_m=0.1, distance_m=2.5), MotionSpec(frames=120, fps=30.0, height_cm=175.0),
                        pixel_noise_px=0.75, seed=seed, detector_errors=det)
    return write_recording(seq, folder / f"syn-{errors}-{seed}", images=False), seq.view_names


def recordings(folder: Path, only: set[str], rig_ids: list[int] | None) -> list[tuple[str, str, Path, list[str]]]:
    """(group, label, config path, overrides) of every recording, written into folder."""
    out = []
    if "semireal" in only:
        source = semireal.load_source(semireal.SOURCE)
        for seed, rig in semireal.rigs():
            if rig_ids is not None and seed not in rig_ids:
                continue
            path, _ = semireal.build(rig, source, folder, seed)
            out.append(("semireal-wide" if rig.wide else "semireal", rig.label, path, []))
    if "synthetic" in only:
        for errors, seeds in (("realistic", (0, 1, 2)), ("gaussian", (0,))):
            for s in seeds:
                path, names = _synthetic_recording(folder, s, errors)
                out.append((f"synthetic-{errors}", f"{errors}-{s}", path,
                            [f"cameras.primary={names[0]}", f"cameras.stereo={names[1]}",
                             f'cameras.views=["{names[0]}", "{names[1]}"]']))
    return out


def _bone_spread(meas) -> list[float]:
    """Per bone (forearm, upper arm, shoulder width) the relative robust spread (1.4826 MAD / median) of the
    triangulated joints' bone lengths over the frames (what the all-views calibration measures on)."""
    from tracker.choose.proportions import BONE_PAIRS, bone_lengths
    from tracker.geometry.skeleton import Joint

    pts = np.stack([m.fixed for m in meas]).copy()
    pts[:, Joint.R_WRIST] = [m.wrists[0] for m in meas]
    pts[:, Joint.L_WRIST] = [m.wrists[1] for m in meas]
    bl = bone_lengths(pts)
    out = []
    for name, _ in BONE_PAIRS:
        x = bl[name][np.isfinite(bl[name])]
        m = float(np.median(x))
        out.append(round(1.4826 * float(np.median(np.abs(x - m))) / m, 3))
    return out


def run_one(path: Path, overrides: list[str], variant_overrides, e_cache: dict) -> dict:
    cfg = load_config(path, ["measurements.joints=all-views", *overrides, *variant_overrides])
    t0 = time.perf_counter()
    res = pipeline.run(cfg, sink=None, offline=True, images=False)
    dt = time.perf_counter() - t0
    T = len(res.frames)
    ref = summary.load_reference(cfg, T)
    key = str(path)
    if key not in e_cache:
        cams = cfg.load_cameras()
        views = tuple(cfg.views) or tuple(cams)
        ip, is_ = views.index(cfg.cameras.primary), views.index(cfg.cameras.stereo)
        pair = [cams[cfg.cameras.primary], cams[cfg.cameras.stereo]]
        uv = np.stack([np.stack([m.uv_px[ip, J], m.uv_px[is_, J]]) for m in res.measurements], axis=1)
        tri = np.full((T, 7, 3), np.nan)
        tri[:, J] = triangulate(pair, uv)
        e_cache[key] = figures.median_mm(tri, ref)
    c = figures.median_mm(res.final, ref)
    spread = _bone_spread(res.measurements)
    return {"bone_rel_spread": spread, "c_mm": round(c, 1), "e_mm": round(e_cache[key], 1), "c_over_e": round(c / e_cache[key], 4),
            "L": None if res.L is None else round(float(res.L), 3), "time_s": round(dt, 1)}


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    names = argv[argv.index("--variants") + 1].split(";") if "--variants" in argv else ["auto"]
    only = set(argv[argv.index("--only") + 1].split(",")) if "--only" in argv else {"semireal", "synthetic"}
    rig_ids = [int(x) for x in argv[argv.index("--rigs") + 1].split(",")] if "--rigs" in argv else None
    out: dict = {"date": time.strftime("%Y-%m-%d"), "variants": {n: {} for n in names}}
    e_cache: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        recs = recordings(Path(tmp), only, rig_ids)
        for group, label, path, ov in recs:          # alternate the variants recording by recording
            for n in names:
                overrides, consts = parse(n)
                with offline_constants(consts):
                    row = run_one(path, ov, overrides, e_cache)
                out["variants"][n].setdefault(group, {})[label] = row
                print(f"# {n:30s} {label:32s} c {row['c_mm']:6.1f} e {row['e_mm']:6.1f} "
                      f"c/e {row['c_over_e']:.3f} L {row['L']} spread {row['bone_rel_spread']}", file=sys.stderr, flush=True)
    for n, groups in out["variants"].items():
        for g, rows in list(groups.items()):
            ce = np.array([r["c_over_e"] for r in rows.values()])
            groups[g] = {"median": round(float(np.median(ce)), 4), "max": round(float(ce.max()), 4), "rows": rows}
    print(json.dumps(out))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
