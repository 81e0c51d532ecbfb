"""Primary mode with the proportion prior and the narrowed L window (issue 12, part 4).

Runs ``pipeline.run`` in ``measurements.joints = "primary"`` on
  - the 12 ordered camera pairs of the shared recording (``accuracy.real_pair``: the pair's two
    views; (e) the pair's reprojection-minimising triangulation), and
  - the 12 semi-real rigs of ``benchmarks/semireal.py`` (default generator; (e) plain pixel DLT of
    the rig's two views, as in that benchmark),
for one or more variants, and prints one JSON line: per pair / rig (c), (e), (c)/(e), coverage,
L, the proportions and the calibration's identifiability verdict; per variant the medians and
maxima of (c)/(e).

A variant is ``NAME:WINDOW:OVERRIDE,OVERRIDE...``: WINDOW is the relative L window of the
rebuilt candidates (``choose.body_model.L_WINDOW``, set for the run), the overrides are ``--set``
style config keys, e.g. ``prior:0.01:experimental.prior=true``, or ``offline.NAME=JSON`` to set a
constant of ``run/offline.py``, ``run/fit_setup.py`` or ``choose/body_model.py`` for the run (used for the experiments of benchmarks/README.md). Default: the starting settings
(``base:0.06:experimental.prior=false``) and the shipped ones (``new:<L_WINDOW>:``).

Run: PYTHONPATH=. .venv/bin/python benchmarks/proportion_prior.py [--quick] [--only real|semireal]
     [VARIANT ...]     (about 2-4 min a variant on the shared 2-core machine; --quick: 3 pairs, 3 rigs)
     .venv/bin/python benchmarks/proportion_prior.py --markdown FILE
"""

from __future__ import annotations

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

import accuracy  # noqa: E402
import semireal  # noqa: E402

from tracker.io.config import load_config  # noqa: E402
from tracker.choose import body_model  # noqa: E402
from tracker.run import fit_setup, offline, pipeline, summary  # noqa: E402

QUICK_PAIRS = (("cam_01", "cam_04"), ("cam_04", "cam_01"), ("cam_01", "cam_02"))
RIG_DIR = Path("/tmp/proportion_prior_rigs")


def _status(res) -> str:
    rep = getattr(res, "calibration", None) or {}
    return str(rep.get("identified", "")) + (f" ({rep.get('reason')})" if rep.get("reason") else "")


def real_rows(pairs, extra: tuple[str, ...]) -> dict:
    rows = {}
    for p, s in pairs:
        cfg = load_config(accuracy.REAL_CONFIG, [f"cameras.primary={p}", f"cameras.stereo={s}",
                                                 f'cameras.views=["{p}", "{s}"]', "measurements.joints=primary",
                                                 *extra])
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
        T = len(res.frames)
        ref = summary.load_reference(cfg, T)
        cams = cfg.load_cameras()
        pair = [cams[p], cams[s]]
        J = summary.ARM_JOINTS
        uv = np.stack([np.stack([m.uv_px[0, J], m.uv_px[1, J]]) for m in res.measurements], axis=1)
        tri = np.full((T, 7, 3), np.nan)
        tri[:, J] = accuracy.triangulate(pair, uv)
        c, e = accuracy._med(res.final, ref), accuracy._med(tri, ref)
        has = np.all(np.isfinite(ref[:, J]), axis=(1, 2))
        rows[f"{p}+{s}"] = {"c": c, "e": e, "c_over_e": c / e, "coverage_c": accuracy._coverage(res.final[has]),
                            "L": res.L, "proportions_cm": summary._props(res.proportions),
                            "calibration": _status(res)}
    return rows


def semireal_rows(quick: bool, extra: tuple[str, ...]) -> dict:
    source = semireal.load_source(semireal.SOURCE)
    rows = {}
    for seed, rig in semireal.rigs(quick):
        folder = RIG_DIR / rig.label
        rec = semireal.make_semireal(source, rig, seed=seed)
        cfg_path = folder / "recording.toml"
        if not cfg_path.is_file():
            cfg_path = semireal.write_semireal(rec, folder, name=f"sr{seed}")
        ref = rec.joints
        dlt = semireal._joints(semireal.pixel_dlt(rec.cameras, rec.uv_px[:, :, semireal.KP_ARM]))
        e = semireal._med(dlt, ref)
        cfg = load_config(cfg_path, ["measurements.joints=primary", *extra])
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
        c = semireal._med(res.final, ref)
        rows[rig.label] = {"c": c, "e": e, "c_over_e": c / e, "coverage_c": semireal._coverage(res.final, ref),
                           "L": res.L, "proportions_cm": summary._props(res.proportions),
                           "calibration": _status(res)}
    return rows


def _stats(rows: dict) -> dict:
    r = np.array([v["c_over_e"] for v in rows.values()])
    cov = np.array([v["coverage_c"] for v in rows.values()])
    return {"median": float(np.median(r)), "min": float(np.min(r)), "max": float(np.max(r)),
            "min_coverage": float(np.min(cov))}


def run_variant(spec: str, quick: bool, only: str | None) -> dict:
    name, window, overrides = (spec.split(":", 2) + ["", ""])[:3]
    extra = tuple(o for o in overrides.split(",") if o and not o.startswith("offline."))
    for o in overrides.split(","):   # offline.NAME=VALUE: a module constant of run/offline.py, run/fit_setup.py or choose/body_model.py, for the run
        if o.startswith("offline."):
            key, value = o[len("offline."):].split("=", 1)
            for owner in (offline, fit_setup, body_model):   # the fit's and the L window's constants moved out
                if hasattr(owner, key):
                    setattr(owner, key, json.loads(value))
    body_model.L_WINDOW = float(window) if window else body_model.L_WINDOW
    out: dict = {"variant": name, "L_WINDOW": body_model.L_WINDOW, "overrides": list(extra)}
    t0 = time.perf_counter()
    if only in (None, "real"):
        pairs = QUICK_PAIRS if quick else list(itertools.permutations(accuracy.CAMS, 2))
        out["real"] = real_rows(pairs, extra)
        out["real_stats"] = _stats(out["real"])
    if only in (None, "semireal"):
        out["semireal"] = semireal_rows(quick, extra)
        out["semireal_stats"] = _stats(out["semireal"])
    out["time_s"] = round(time.perf_counter() - t0, 1)
    return out


def markdown(out: dict) -> str:
    lines = []
    for part in ("real", "semireal"):
        variants = [v for v in out["variants"] if part in v]
        if not variants:
            continue
        head = "| pair | (e) | " + " | ".join(f"{v['variant']} (c) | (c)/(e) | cov" for v in variants) + " |"
        lines += [head, "|---|---|" + "---|---|---|" * len(variants)]
        for key in variants[0][part]:
            cells = [f"{variants[0][part][key]['e']:.0f}"]
            for v in variants:
                r = v[part][key]
                cells += [f"{r['c']:.0f}", f"{r['c_over_e']:.2f}", f"{100 * r['coverage_c']:.0f}%"]
            lines.append(f"| {key} | " + " | ".join(cells) + " |")
        for v in variants:
            s = v[f"{part}_stats"]
            lines.append(f"\n{v['variant']} (L window +-{100 * v['L_WINDOW']:.0f} %, {' '.join(v['overrides']) or '-'}): "
                         f"(c)/(e) median {s['median']:.2f}, {s['min']:.2f}-{s['max']:.2f}; "
                         f"coverage >= {100 * s['min_coverage']:.0f}%")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if "--markdown" in argv:
        print(markdown(json.loads(Path(argv[argv.index("--markdown") + 1]).read_text())))
        return
    quick = "--quick" in argv
    only = argv[argv.index("--only") + 1] if "--only" in argv else None
    skip = {argv.index("--only") + 1} if "--only" in argv else set()
    specs = [a for i, a in enumerate(argv) if not a.startswith("--") and i not in skip]
    specs = specs or ["base:0.06:experimental.prior=false", f"new:{body_model.L_WINDOW}:"]
    out = {"machine": accuracy._machine(), "date": time.strftime("%Y-%m-%d"),
           "variants": [run_variant(s, quick, only) for s in specs]}
    print(json.dumps(accuracy._round(out)))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
