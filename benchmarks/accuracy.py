"""Accuracy of the branch choice, through the real pipeline (issues 4 and 12).

For a recording config and a (primary, stereo) camera pair, ``figures.evaluate`` runs
``pipeline.run`` with ``cameras.views = [primary, stereo]`` (so "all-views" means the two views of
the pair and the two-view triangulation is the fair baseline) and reports the median elbow and
shoulder error (mm) against the reference of (a) the smallest closing residual per frame, (b) the
online tracker, (c) the final output (offline), (d) the per-frame oracle, (e) the
reprojection-minimising triangulation of the pair (``triangulation.triangulate``), plain pixel DLT
beside it, and here also aniposelib's ``triangulate_optim`` with limb constraints ("optim", its own
venv through ``bench_common.run_aniposelib``; skipped with a note when that cannot run), the
share of frames where (b) and (c) picked the oracle's candidate, and coverage.

Sections: real pairs of ../shared/data/pose2sim-balancing (12 ordered pairs, both measurement
modes, and primary mode with the bones the pair's all-views run measured,
``skeleton.known_bones``); semi-real rigs (``benchmarks/semireal.py``'s 12 rigs: real motion,
real detector errors, virtual stereo pairs); synthetic narrow-baseline stereo
(``tracker.synthetic``) with 0.75 px Gaussian noise and with its realistic detector errors
(``DetectorErrors``); then the targets of issue 12, met or not (``accuracy_report``).

Run: PYTHONPATH=. .venv/bin/python benchmarks/accuracy.py [--quick]   (one JSON line; --quick:
     cam_01+cam_04, 3 semi-real rigs, one synthetic seed)
     .venv/bin/python benchmarks/accuracy.py --markdown FILE   (every table from a saved line)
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

import figures  # noqa: E402
import semireal  # noqa: E402
from accuracy_report import markdown  # noqa: E402
from bench_common import REAL_CONFIG, SHARED, machine, markdown_asked, round_floats, run_aniposelib  # noqa: E402
from figures import evaluate  # noqa: E402

from tracker.io.config import load_config  # noqa: E402

CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
REAL_MODES = ("primary", "all-views", "primary-known-bones")
#: the synthetic error models: independent Gaussian noise of 0.75 px; plus tracker.synthetic's DetectorErrors()
#: (bias shared by the two views); plus DetectorErrors(shared_bias=False) (the bias mixed with rho too)
SYNTH_ERRORS = ("gaussian", "realistic", "realistic-whole")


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
              distance_m: float = 2.5, noise_px: float = 0.75, errors: str = "gaussian") -> dict:
    """A narrow-baseline stereo sequence, arms gesturing toward and away from the cameras.

    errors : "gaussian" (only ``noise_px``), "realistic" (plus ``DetectorErrors()``: biased,
        time- and view-correlated keypoint errors and outliers, the bias shared by the two views)
        or "realistic-whole" (``DetectorErrors(shared_bias=False)``).
    """
    from tracker.synthetic.detector_errors import DetectorErrors
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    det = {"realistic": DetectorErrors(), "realistic-whole": DetectorErrors(shared_bias=False)}.get(errors)
    seq = make_sequence(RigSpec(baseline_m=baseline_m, distance_m=distance_m),
                        MotionSpec(frames=frames, fps=30.0, height_cm=175.0), pixel_noise_px=noise_px, seed=seed,
                        detector_errors=det)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_recording(seq, Path(tmp) / "rec", images=False)
        names = seq.view_names
        cfg = load_config(path, [f"measurements.joints={joints_mode}", f"cameras.primary={names[0]}",
                                 f"cameras.stereo={names[1]}", f'cameras.views=["{names[0]}", "{names[1]}"]'])
        return evaluate(cfg)


def _block(rows: dict) -> dict:
    """A mode's rows with the medians and maxima of its ratios over the pairs."""
    out: dict = {"pairs": rows}
    for k in ("c_over_e", "c_over_dlt", "c_over_optim", "b_over_c"):
        v = np.array([r.get(k, np.nan) for r in rows.values()], dtype=float)
        if np.any(np.isfinite(v)):
            out[f"median_{k}"], out[f"max_{k}"] = float(np.nanmedian(v)), float(np.nanmax(v))
    out["median_c_picks_oracle"] = float(np.median([r["c_picks_oracle"] for r in rows.values()]))
    out["min_coverage_c"] = float(np.min([r["coverage_c"] for r in rows.values()]))
    return out


def real_section(quick: bool) -> dict:
    """The shared recording's ordered pairs in every mode, aniposelib's column added (or the note why not)."""
    pairs = [("cam_01", "cam_04")] if quick else list(itertools.permutations(CAMS, 2))
    out: dict = {}
    for mode in REAL_MODES:
        if mode == "primary-known-bones":
            # the two-step workflow: the bones an all-views run of the pair measured, then one
            # view with them (``skeleton.known_bones``). Not the primary-mode premise:
            # the bones come from the second view of the same take.
            av = out["all-views"]
            out[mode] = {f"{p}+{s}": real_pair(p, s, "primary", known_bones_overrides(av[f"{p}+{s}"]))
                         for p, s in pairs}
        else:
            out[mode] = {f"{p}+{s}": real_pair(p, s, mode) for p, s in pairs}
    names = [n.split("+") for n in out["all-views"]]
    jobs = [(SHARED / "calibration.toml", pq, out["all-views"]["+".join(pq)]["_uv_limbs"], [(0, 1)]) for pq in names]
    ani = run_aniposelib(jobs)
    if not isinstance(ani, str):
        for pq, a in zip(names, ani):
            for mode in REAL_MODES:
                figures.add_optim(out[mode]["+".join(pq)], a["optim_0"])
    res = {f"real_{mode}": _block(rows) for mode, rows in out.items()}
    if isinstance(ani, str):
        res["aniposelib_real"] = ani
    return res


def semireal_section(quick: bool) -> dict:
    """``semireal.py``'s default rigs (--quick: 3 parallel ones), both modes, with aniposelib's column."""
    chosen = semireal.rigs()
    if quick:
        chosen = [chosen[i] for i in semireal.QUICK]
    with tempfile.TemporaryDirectory() as tmp:
        rows, note = semireal.run_rigs(chosen, Path(tmp))
    out: dict = {"rigs": rows}
    if note:
        out["aniposelib"] = note
    return out


def synthetic_section(quick: bool) -> dict:
    syn = {}
    for errors in SYNTH_ERRORS:
        for mode in ("primary", "all-views"):
            rows = [synthetic(mode, seed=s, errors=errors) for s in ((0,) if quick else (0, 1, 2))]
            syn[f"{mode} {errors}"] = {"seeds": rows, "errors": errors, "mode": mode,
                                       "median_c_over_e": float(np.median([r["c_over_e"] for r in rows])),
                                       "max_c_over_e": float(np.max([r["c_over_e"] for r in rows])),
                                       "median_c_over_dlt": float(np.median([r["c_over_dlt"] for r in rows]))}
    return syn


def main(argv: list[str]) -> None:
    if markdown_asked(argv, markdown):
        return
    logging.basicConfig(level=logging.ERROR)
    quick = "--quick" in argv
    t0 = time.perf_counter()
    out: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "quick": quick}
    if SHARED.is_dir():
        out.update(real_section(quick))
        out["semireal"] = semireal_section(quick)
    else:
        out["real"] = f"skipped: {SHARED} not found"
    out["synthetic"] = synthetic_section(quick)
    out["minutes"] = (time.perf_counter() - t0) / 60.0
    print(json.dumps(round_floats(out), default=str))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
