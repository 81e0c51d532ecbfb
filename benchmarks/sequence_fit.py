"""The sequence fit's variants on the shared recording's 12 ordered pairs (issue 12, part 3).

For each variant (``experimental.refine`` and the fit's module constants of ``tracker.run.offline``),
runs ``benchmarks/accuracy.py``'s ``real_pair`` on every ordered pair in both measurement modes
and prints one JSON line: per mode and pair the (c) final error (mm) over (e) the pair's
reprojection-minimising triangulation, their median and max, and the offline pass's time.

Run: PYTHONPATH=. .venv/bin/python benchmarks/sequence_fit.py [--quick] [--variants 'a;b;...'] [--modes m1,m2]
     PYTHONPATH=. .venv/bin/python benchmarks/sequence_fit.py --semireal [--quick] [--variants ...]   (the
         12 semi-real rigs of benchmarks/semireal.py, (c) over their plain DLT)
     PYTHONPATH=. .venv/bin/python benchmarks/sequence_fit.py --long 10000   (the fit alone, time and memory)
(--quick: cam_01+cam_04, cam_04+cam_01, cam_03+cam_04 and cam_01+cam_03 only)
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy
import figures
import semireal

from tracker.run import fit_setup, offline

#: name -> (config overrides, offline module constants)
VARIANTS = {
    "frame": (("experimental.refine=frame",), {}),
    "seq": (("experimental.refine=sequence",), {}),
    "auto": ((), {}),
}
QUICK = (("cam_01", "cam_04"), ("cam_04", "cam_01"), ("cam_03", "cam_04"), ("cam_01", "cam_03"))


def parse(name: str) -> tuple[tuple[str, ...], dict]:
    """A variant by name, or ``seq:acc=0.5/f=1/bone=10/passes=1/dof=0`` (bone, passes: all-views; bonep, passesp: primary) (offline's FIT_* constants);
    ``auto:...`` the same constants with ``experimental.refine`` left at its default."""
    if name in VARIANTS:
        return VARIANTS[name]
    keys = {"acc": "FIT_ACCEL_GAIN", "passes": "FIT_PASSES", "dof": "FIT_DOF", "floor": "FIT_SIGMA_FLOOR", "dscale": "FIT_DEPTH_SCALE",
            "nfev": "FIT_MAX_NFEV", "minspread": "FIT_BONE_MIN_SPREAD"}
    consts: dict = {}
    for item in name.split(":", 1)[1].split("/"):
        k, v = item.split("=")
        if k in ("bone", "bonep", "passes", "passesp"):
            name_ = "FIT_BONE_GAIN" if k.startswith("bone") else "FIT_PASSES"
            old = consts.get(name_, tuple(getattr(offline, name_)))
            val = float(v) if name_ == "FIT_BONE_GAIN" else int(v)
            consts[name_] = (old[0], val) if not k.endswith("p") else (val, old[1])
        elif k == "f":
            consts["FIT_LOSS"] = ("soft_l1", float(v)) if float(v) > 0 else ("linear", 1.0)
        else:
            consts[keys[k]] = int(v) if k in ("passes", "dof", "dscale", "nfev") else float(v)
    return (() if name.startswith("auto:") else ("experimental.refine=sequence",)), consts


@contextlib.contextmanager
def offline_constants(consts: dict):
    """Set the sequence fit's module constants (``run.fit_setup``, and ``run.offline`` which imports some of
    them by name) for a variant, restoring them afterwards."""
    owners = [m for m in (offline, fit_setup)]
    saved = [(m, k, getattr(m, k)) for k in consts for m in owners if hasattr(m, k)]
    missing = [k for k in consts if not any(hasattr(m, k) for m in owners)]
    if missing:
        raise SystemExit(f"unknown constant(s): {', '.join(missing)}")
    for m, k, _ in saved:
        setattr(m, k, consts[k])
    try:
        yield
    finally:
        for m, k, v in saved:
            setattr(m, k, v)


def run_variant(name: str, pairs, modes) -> dict:
    overrides, consts = parse(name)
    with offline_constants(consts):
        out = {}
        for mode in modes:
            rows = {}
            for p, s in pairs:
                r = accuracy.real_pair(p, s, mode, tuple(overrides))
                rows[f"{p}+{s}"] = {"c_mm": round(r["c_offline_final"], 2), "e_mm": round(r["e_reproj"], 2),
                                    "c_over_e": round(r["c_over_e"], 4), "time_s": r["time_s"],
                                    "coverage_c": r["coverage_c"]}
            ce = np.array([r["c_over_e"] for r in rows.values()])
            out[mode] = {"median": round(float(np.median(ce)), 4), "max": round(float(ce.max()), 4),
                         "median_mm": round(float(np.median([r["c_mm"] for r in rows.values()])), 2),
                         "pairs": rows}
        return out


def semireal_variant(name: str, recs: list, modes) -> dict:
    """(c)/DLT per semi-real rig (``benchmarks/semireal.py``'s rigs, written once) for one variant."""
    from tracker.io.config import load_config
    from tracker.run import pipeline

    overrides, consts = parse(name)
    with offline_constants(consts):
        out = {}
        for mode in modes:
            rows = {}
            for label, cfg_path, ref, e_dlt in recs:
                cfg = load_config(cfg_path, [f"measurements.joints={mode}", *overrides])
                t0 = time.perf_counter()
                res = pipeline.run(cfg, sink=None, offline=True, images=False)
                c = figures.median_mm(res.final, ref)
                rows[label] = {"c_mm": round(c, 1), "c_over_e": round(c / e_dlt, 4),
                               "time_s": round(time.perf_counter() - t0, 2)}
            ce = np.array([r["c_over_e"] for r in rows.values()])
            out[mode] = {"median": round(float(np.median(ce)), 4), "max": round(float(ce.max()), 4),
                         "median_mm": round(float(np.median([r["c_mm"] for r in rows.values()])), 1),
                         "pairs": rows}
        return out


def semireal_recs(folder: Path, quick: bool) -> list:
    """(label, config path, reference (T, 7, 3), DLT error mm) of the semi-real rigs, written into folder."""
    from tracker.geometry.triangulation import triangulate_dlt
    from tracker.run.summary import ARM_JOINTS

    source = semireal.load_source(semireal.SOURCE)
    recs = []
    for seed, rig in semireal.rigs(quick):
        path, rec = semireal.build(rig, source, folder, seed)
        dlt = np.full_like(rec.joints, np.nan)
        # the arm keypoints (RElbow, RShoulder, LShoulder, LElbow) are 1-4 in both layouts
        dlt[:, ARM_JOINTS] = triangulate_dlt(list(rec.cameras), rec.uv_px[:, :, [1, 2, 3, 4]])
        recs.append((rig.label, path, rec.joints, figures.median_mm(dlt, rec.joints)))
    return recs


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if "--long" in argv:
        print(json.dumps(long_fit(int(argv[argv.index("--long") + 1]))))
        return
    if "--semireal" in argv:
        import tempfile

        names = argv[argv.index("--variants") + 1].split(";") if "--variants" in argv else ["frame", "seq"]
        modes = argv[argv.index("--modes") + 1].split(",") if "--modes" in argv else ["all-views", "primary"]
        with tempfile.TemporaryDirectory() as tmp:
            recs = semireal_recs(Path(tmp), "--quick" in argv)
            out = {"date": time.strftime("%Y-%m-%d"), "semireal": True,
                   "variants": {n: semireal_variant(n, recs, modes) for n in names}}
        print(json.dumps(out))
        return
    pairs = QUICK if "--quick" in argv else list(itertools.permutations(accuracy.CAMS, 2))
    names = argv[argv.index("--variants") + 1].split(";") if "--variants" in argv else ["frame", "seq"]
    modes = argv[argv.index("--modes") + 1].split(",") if "--modes" in argv else ["all-views", "primary"]
    out = {"date": time.strftime("%Y-%m-%d"), "variants": {n: run_variant(n, pairs, modes) for n in names}}
    print(json.dumps(out))


def long_fit(T: int = 10_000) -> dict:
    """Time and memory of ``fit_sequence`` alone on a T-frame synthetic track (2 views, 3 m, noisy)."""
    import resource

    sys.path.insert(0, str(ROOT / "tests"))
    from test_sequence_fit import CAMS, _settings, pixels, track

    from tracker.choose.sequence_fit import fit_sequence

    rng = np.random.default_rng(0)
    P = track(T)
    uv = pixels(P) + rng.normal(0, 2.0, (T, 2, 7, 2))
    x0 = P + rng.normal(0, 0.03, P.shape)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    out = fit_sequence(x0, np.ones(T, bool), CAMS, uv, _settings(pixel_std_px=2.0, accel_std_m=4.0 / 30.0**2))
    dt = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"frames": T, "time_s": round(dt, 2), "ms_per_frame": round(1e3 * dt / T, 3),
            "max_rss_growth_mb": round((rss1 - rss0) / 1024, 1),
            "start_mm": round(1e3 * float(np.median(np.linalg.norm(x0 - P, axis=-1))), 1),
            "fit_mm": round(1e3 * float(np.median(np.linalg.norm(out - P, axis=-1))), 1)}


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
