"""The tracker on semi-real rigs: real motion and real detector errors seen by virtual stereo pairs (issue 12).

Builds virtual rigs around the shared recording's reference motion with
``tracker.synthetic.semireal`` (parallel pairs with baselines 6-15 cm at 1.5-4 m, rho 0.5-0.85,
from the side of each real camera, and two wide pairs), writes each into a temporary folder and
runs ``figures.evaluate`` (``pipeline.run``) on it in ``all-views`` and ``primary`` mode: the
figures (a) to (e) of benchmarks/accuracy.py, aniposelib's ``triangulate_optim`` with limb
constraints (``bench_common.run_aniposelib``, its own venv) and coverage, per rig and mode.
benchmarks/accuracy.py's semi-real section is :func:`run_rigs` on the default rigs.

The parallel rigs run twice here: as the generator makes them by default (the second view keeps
the first's mean error per joint, rho mixes what varies about it) and with ``shared_bias=False``
(the whole error mixed, ``rho e1 + sqrt(1 - rho^2) e_other``: the second view's bias is then
1.37-1.41 times the first's), to show how much the figures depend on that assumption
(benchmarks/README.md "Semi-real rigs").

Run: PYTHONPATH=. .venv/bin/python benchmarks/semireal.py [--quick] [--keep DIR]   (one JSON line;
     about 10 min, --quick 4 rigs and no second variant)
     .venv/bin/python benchmarks/semireal.py --markdown FILE   (the README tables from a saved line)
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
from bench_common import SHARED, fmt, machine, markdown_asked, round_floats, run_aniposelib  # noqa: E402

from tracker.io.config import load_config  # noqa: E402
from tracker.synthetic.semireal import VirtualRig, load_source, make_semireal, write_semireal  # noqa: E402

SOURCE = ROOT / "configs" / "pose2sim-balancing.toml"
MODES = ("all-views", "primary")
FIG_COLS = ("a_smallest_residual", "b_online", "c_offline_final", "d_oracle", "e_reproj", "dlt", "optim")

#: the rigs: (side, baseline cm, distance m, rho) parallel pairs, then wide pairs (side, other, distance m)
PARALLEL = (
    ("cam_01", 6, 1.5, 0.50), ("cam_01", 12, 3.0, 0.85), ("cam_01", 10, 2.5, 0.70),
    ("cam_02", 8, 2.0, 0.70), ("cam_02", 15, 4.0, 0.60), ("cam_02", 6, 3.0, 0.85),
    ("cam_03", 10, 2.5, 0.75), ("cam_03", 7, 1.7, 0.55),
    ("cam_04", 10, 2.0, 0.80), ("cam_04", 14, 3.5, 0.65),
)
WIDE = (("cam_01", "cam_04", 3.0), ("cam_02", "cam_03", 3.0))
QUICK = (0, 3, 8)


def rigs(quick: bool = False, shared_bias: bool = True) -> list[tuple[int, VirtualRig]]:
    """(seed, rig) pairs; the seed is the rig's index in the full list (so --quick rows match the full run's).
    ``shared_bias=False``: the parallel rigs only, with the whole error mixed."""
    par = [VirtualRig(s, baseline_m=b / 100.0, distance_m=d, rho=r, shared_bias=shared_bias)
           for s, b, d, r in PARALLEL]
    if not shared_bias:
        return list(enumerate(par))
    wide = [VirtualRig(a, wide_with=b, distance_m=d) for a, b, d in WIDE]
    every = list(enumerate(par + wide))
    return [every[i] for i in QUICK + (len(par),)] if quick else every


def build(rig: VirtualRig, source, folder: Path, seed: int):
    """Write one rig's recording into ``folder / rig.label``: (its config path, the SemiRealRecording)."""
    rec = make_semireal(source, rig, seed=seed)
    return write_semireal(rec, folder / rig.label, name=f"sr{seed}"), rec


def rig_configs(every: list, rig_ids, folder: Path):
    """(rig, config path) for ``every[i]`` (seed, rig) of each i in ``rig_ids``: a rig already written in
    ``folder`` (a ``--keep`` folder) is reused, the others are built (the source is read once, when needed)."""
    source = None
    for i in rig_ids:
        seed, rig = every[i]
        cfg_path = folder / rig.label / "recording.toml"
        if not cfg_path.is_file():
            source = source or load_source(SOURCE)
            cfg_path, _ = build(rig, source, folder, seed)
        yield rig, cfg_path


def evaluate_rig(rig: VirtualRig, source, folder: Path, seed: int) -> dict:
    """One rig: ``figures.evaluate`` in both modes, with what made the rig."""
    cfg_path, rec = build(rig, source, folder, seed)
    row = {"rig": rig.label, "wide": rig.wide, "error_from": "+".join(rec.real), "shift": rec.shift,
           "median_arm_px": rec.info()["median_arm_error_px"], "_calib": cfg_path.parent / "calibration.toml",
           "_names": [c.name for c in rec.cameras]}
    for mode in MODES:
        row[mode] = figures.evaluate(load_config(cfg_path, [f"measurements.joints={mode}"]))
    return row


def add_aniposelib(rows: list[dict]) -> str | None:
    """aniposelib's ``triangulate_optim`` of each rig's two views into both modes' figures; None or why not.
    The calibrations must still exist (call inside the rigs' folder's lifetime)."""
    jobs = [(r["_calib"], r["_names"], r[MODES[0]]["_uv_limbs"], [(0, 1)]) for r in rows]
    ani = run_aniposelib(jobs)
    if isinstance(ani, str):
        return ani
    for r, a in zip(rows, ani):
        for mode in MODES:
            figures.add_optim(r[mode], a["optim_0"])
    return None


def run_rigs(chosen: list[tuple[int, VirtualRig]], folder: Path) -> tuple[list[dict], str | None]:
    """Every chosen (seed, rig): rows with aniposelib's column, and the note when it was skipped."""
    source = load_source(SOURCE)
    rows = [evaluate_rig(rig, source, folder, seed) for seed, rig in chosen]
    return rows, add_aniposelib(rows)


def stats(rows: list[dict], mode: str) -> dict:
    """Median, min and max over the rigs of the ratios and coverages; how many rigs are worse than (e)."""
    out = {}
    for k in ("c_over_e", "c_over_dlt", "c_over_optim", "b_over_c", "coverage_c", "coverage_b"):
        v = np.array([r[mode].get(k, np.nan) for r in rows], dtype=float)
        if np.any(np.isfinite(v)):
            out[k] = {"median": float(np.nanmedian(v)), "min": float(np.nanmin(v)), "max": float(np.nanmax(v))}
    out["c_worse_than_e"] = int(sum(r[mode]["c_over_e"] > 1.0 for r in rows))
    out["rigs"] = len(rows)
    return out



def table(rows: list[dict], mode: str) -> list[str]:
    """One mode's markdown table and its summary line."""
    lines = ["| rig | px (v0, v1) | (a) | (b) | (c) | (d) | (e) | DLT | optim | (c)/(e) | (c)/optim | (b)/(c) "
             "| cov (b) | cov (c) | L |", "|---" * 15 + "|"]
    for r in rows:
        m = r[mode]
        px = ", ".join(f"{v:.1f}" for v in r["median_arm_px"])
        lines.append(f"| {r['rig']} | {px} | " + " | ".join(fmt(m.get(k), ".0f") for k in FIG_COLS)
                     + " | " + " | ".join(fmt(m.get(k), ".2f") for k in ("c_over_e", "c_over_optim", "b_over_c"))
                     + f" | {100 * m['coverage_b']:.0f}% | {100 * m['coverage_c']:.0f}% | {m['L']:.3f} |")
    s = stats(rows, mode)
    parts = [f"{mode}, {len(rows)} rigs: (c)/(e) median {s['c_over_e']['median']:.2f} "
             f"({s['c_over_e']['min']:.2f}-{s['c_over_e']['max']:.2f}), worse than (e) on {s['c_worse_than_e']}"]
    for k, name in (("c_over_optim", "(c)/optim"), ("b_over_c", "(b)/(c)")):
        if k in s:
            parts.append(f"{name} median {s[k]['median']:.2f} ({s[k]['min']:.2f}-{s[k]['max']:.2f})")
    parts.append(f"coverage (c) {100 * s['coverage_c']['min']:.0f}-{100 * s['coverage_c']['max']:.0f}%")
    return lines + ["", "- " + "; ".join(parts)]


def markdown(out: dict) -> str:
    lines = [f"Measured {out['date']} on {out['machine']} (seed = the rig's index in `benchmarks/semireal.py`'s list).",
             ""]
    if out.get("aniposelib"):
        lines += [f"aniposelib: {out['aniposelib']}", ""]
    for key, title in (("rigs", "Default generator (bias shared, rho on what varies)"),
                       ("rigs_whole", "The whole error mixed (`shared_bias=False`), the parallel rigs")):
        for mode in MODES if out.get(key) else ():
            lines += [f"**{title}: {mode}**", ""] + table(out[key], mode) + [""]
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if markdown_asked(argv, markdown):
        return
    logging.basicConfig(level=logging.ERROR)
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    keep = Path(argv[argv.index("--keep") + 1]) if "--keep" in argv else None
    out: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d")}
    quick = "--quick" in argv
    with tempfile.TemporaryDirectory() as tmp:
        folder = keep or Path(tmp)
        out["rigs"], note = run_rigs(rigs(quick), folder)
        if not quick:
            out["rigs_whole"], note = run_rigs(rigs(shared_bias=False), folder)
    if note:
        out["aniposelib"] = note
    print(json.dumps(round_floats(out), default=str))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
