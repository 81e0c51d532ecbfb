"""The tracker on semi-real rigs drawn at random, split into a tuning half and a reporting half (issue 26).

Each seed draws one parallel rig around the shared take's reference motion
(``tracker.synthetic.semireal``): the side camera among the take's four, baseline 6-15 cm,
distance 1.5-3.5 m, rho 0.5-0.85, the error model (the bias shared, or the whole error mixed,
``--mix-whole``) and a person scale 0.85-1.10 (the reference skeleton scaled about its neck in each
frame: another body size, the same motion and detector errors). The rig runs through
``figures.evaluate`` (``pipeline.run``) in ``all-views`` and ``primary`` mode; a row keeps the
figures against the reference ((c) final, the offline choice, (e) the pair's
reprojection-minimising triangulation, DLT) and what the run said about itself (its verdict and
flags), so that a rule that needs no reference can be judged on rows it was not tuned on.

Seeds ``TUNE`` are the tuning half: look at them while changing the code. Seeds ``REPORT`` are the
reporting half: the figures quoted in benchmarks/README.md come from them only. A change is judged
on the worst decile (the 90th percentile over the rigs) as well as the median.

A second error model: ``--errors detector`` takes the detector errors from the embedded detector's
keypoints of the same take (``DETECTED``, written by benchmarks/detector.py; mediapipe's biases,
its whole-body left/right flips repaired as the detection stage stores them) instead of OpenPose's.

Run: PYTHONPATH=. .venv/bin/python benchmarks/random_rigs.py [--half tune|report|fresh|fresh2|all] [--out FILE.jsonl]
     [--errors openpose|detector] [--modes primary,all-views]
     (--modes: the modes run, comma-separated, both by default; one JSON line per rig and mode appended
     to FILE, rigs already in it skipped; then the table.
     About 10 s per rig and mode on this machine: 24 rigs x 2 modes, 8 min)
     .venv/bin/python benchmarks/random_rigs.py --table FILE.jsonl   (the table from saved rows)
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

import figures  # noqa: E402
from bench_common import SHARED, machine  # noqa: E402

from tracker.geometry.skeleton import Joint  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.synthetic.semireal import VirtualRig, load_source, make_semireal, write_semireal  # noqa: E402

SOURCE = ROOT / "configs" / "pose2sim-balancing.toml"
#: the second error model: the embedded detector's keypoints of the same take (its labels as the
#: detection stage stores them, the left/right flips repaired), written by benchmarks/detector.py
DETECTED = Path("/tmp/tracker-bench-detector/recordings/keypoints-detected/p2s-detect")
MODES = ("all-views", "primary")
SIDES = ("cam_01", "cam_02", "cam_03", "cam_04")
#: the halves, by seed: tune on the first, report the second (never the other way round). FRESH: drawn
#: after the reporting half had been looked at once for the verdict (its fit floor was changed after two
#: false alarms there), so that the verdict has a held-out set again; use each fresh set once. FRESH2:
#: drawn in session 17 to check the session's code once on rigs no session had looked at
TUNE = tuple(range(0, 24))
REPORT = tuple(range(100, 124))
FRESH = tuple(range(200, 224))
FRESH2 = tuple(range(300, 324))
BASELINE_CM, DISTANCE_M, RHO, PERSON_SCALE = (6.0, 15.0), (1.5, 3.5), (0.5, 0.85), (0.85, 1.10)


def draw(seed: int) -> tuple[VirtualRig, float]:
    """The rig and the person scale of one seed (uniform over the module docstring's ranges)."""
    rng = np.random.default_rng([int(seed), 26])
    side = SIDES[int(rng.integers(len(SIDES)))]
    rig = VirtualRig(side, baseline_m=float(rng.uniform(*BASELINE_CM)) / 100.0,
                     distance_m=float(rng.uniform(*DISTANCE_M)), rho=float(rng.uniform(*RHO)),
                     shared_bias=bool(rng.integers(2)))
    return rig, float(rng.uniform(*PERSON_SCALE))


def scaled_person(source, scale: float):
    """``source`` with its reference points scaled by ``scale`` about the shoulders' midpoint of each frame."""
    pts = source.points
    j = source.joints()
    centre = j[:, Joint.NECK][:, None, :]
    return replace(source, points=centre + scale * (pts - centre))


def load_errors(model: str):
    """The source whose detector errors the rigs get: OpenPose's (``openpose``, the shipped keypoints) or
    the embedded detector's (``detector``: ``DETECTED``, made by ``benchmarks/detector.py``)."""
    if model == "openpose":
        return load_source(SOURCE)
    if not all((DETECTED / v).is_dir() for v in SIDES):
        raise SystemExit(f"{DETECTED} has no detections: run PYTHONPATH=. .venv/bin/python benchmarks/detector.py first")
    return load_source(SOURCE, ["keypoints.model=BODY_25", *(f"keypoints.paths.{v}={DETECTED / v}" for v in SIDES)])


def run_seed(seed: int, source, folder: Path, errors: str = "openpose", modes: tuple[str, ...] = MODES) -> list[dict]:
    """The rows of one seed, one per mode of ``modes``."""
    rig, scale = draw(seed)
    rec = make_semireal(scaled_person(source, scale), rig, seed=seed)
    cfg_path = write_semireal(rec, folder / f"s{seed}", name=f"rr{seed}")
    rows = []
    for mode in modes:
        res = figures.evaluate(load_config(cfg_path, [f"measurements.joints={mode}"]))
        s = res["_summary"]
        rows.append({"seed": seed, "mode": mode, "errors": errors, "rig": rig.label, "side": rig.side,
                     "mix_whole": not rig.shared_bias,
                     "baseline_cm": round(100 * rig.baseline_m, 2), "distance_m": round(rig.distance_m, 3),
                     "rho": round(rig.rho, 3), "person_scale": round(scale, 3),
                     "median_arm_px": rec.info()["median_arm_error_px"],
                     **{k: _r(res[k]) for k in ("c_offline_final", "c_offline_choice", "b_online", "e_reproj", "dlt",
                                                "c_over_e", "c_over_dlt", "L", "time_s")},
                     "final_over_choice": _r(res["c_offline_final"] / res["c_offline_choice"]),
                     # the same on the frames the choice estimates: what the later stages did to its frames
                     "final_over_choice_same_frames": _r(res["c_final_on_choice_frames"] / res["c_offline_choice"]),
                     "verdict": s.get("verdict"), "verdict_figures": (s.get("verdict_detail") or {}).get("figures"),
                     "height_cm": s.get("height_cm"), "reproj_px": s.get("median_reproj_px"),
                     "refinement_gate": s.get("refinement_gate")})
    return rows


def _r(v):
    return None if v is None or not np.isfinite(v) else round(float(v), 4)


def seeds_of(half: str) -> tuple[int, ...]:
    return {"tune": TUNE, "report": REPORT, "fresh": FRESH, "fresh2": FRESH2, "all": TUNE + REPORT}[half]


def pct(v: list[float], q: float) -> float:
    a = np.array([x for x in v if x is not None], float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def table(rows: list[dict]) -> str:
    """Median and worst decile (90th percentile) over the rigs, per error model, half and mode."""
    lines = ["| half | mode | rigs | (c)/(e) median | (c)/(e) p90 | (c)/(e) max | (c)/DLT median | final/choice p90 "
             "| final/choice max | rigs final > 1.05 x choice | verdicts | (c)/DLT > 2 not consistent |",
             "|---" * 12 + "|"]
    models = sorted({r.get("errors", "openpose") for r in rows})
    for errs in models:
        for half, seeds in (("tune", TUNE), ("report", REPORT), ("fresh", FRESH), ("fresh2", FRESH2)):
            for mode in MODES:
                rs = [r for r in rows if r["seed"] in seeds and r["mode"] == mode
                      and r.get("errors", "openpose") == errs]
                if rs:
                    lines.append(_table_row(rs, f"{half} ({errs})" if len(models) > 1 else half, mode))
    return "\n".join(lines)


def _table_row(rs: list[dict], half: str, mode: str) -> str:
    ce = [r["c_over_e"] for r in rs]
    fc = [r["final_over_choice"] for r in rs]
    worse = sum(1 for x in fc if x is not None and x > 1.05)
    same = [r["final_over_choice_same_frames"] for r in rs if r.get("final_over_choice_same_frames") is not None]
    worse = f"{worse} ({sum(1 for x in same if x > 1.05)} on the same frames)" if same else worse
    verdicts: dict[str, int] = {}
    for r in rs:
        k = (r.get("verdict") or "verdict: none").split()[1]
        verdicts[k] = verdicts.get(k, 0) + 1
    over2 = [r for r in rs if (r["c_over_dlt"] or 0.0) > 2.0]
    flagged = sum(1 for r in over2 if not (r.get("verdict") or "").startswith("verdict: consistent"))
    return (f"| {half} | {mode} | {len(rs)} | {pct(ce, 50):.2f} | {pct(ce, 90):.2f} | {pct(ce, 100):.2f} "
            f"| {pct([r['c_over_dlt'] for r in rs], 50):.2f} | {pct(fc, 90):.2f} | {pct(fc, 100):.2f} "
            f"| {worse} | {', '.join(f'{k} {n}' for k, n in sorted(verdicts.items()))} | {flagged} of {len(over2)} |")


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if "--table" in argv:
        path = Path(argv[argv.index("--table") + 1])
        print(table([json.loads(x) for x in path.read_text().splitlines() if x.strip()]))
        return
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    half = argv[argv.index("--half") + 1] if "--half" in argv else "all"
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else ROOT / "benchmarks" / \
        f"random_rigs_{time.strftime('%Y-%m-%d')}.jsonl"
    errors = argv[argv.index("--errors") + 1] if "--errors" in argv else "openpose"
    modes = tuple(argv[argv.index("--modes") + 1].split(",")) if "--modes" in argv else MODES
    done = set()
    if out.is_file():
        done = {json.loads(x)["seed"] for x in out.read_text().splitlines() if x.strip()}
    source = load_errors(errors)
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds_of(half):
            if seed in done:
                continue
            rows = run_seed(seed, source, Path(tmp), errors, modes)
            with out.open("a") as f:
                for r in rows:
                    f.write(json.dumps({**r, "machine": machine(), "date": time.strftime("%Y-%m-%d")}) + "\n")
            print(f"seed {seed}: " + "; ".join(f"{r['mode']} (c)/(e) {r['c_over_e']} final/choice "
                                               f"{r['final_over_choice']} {r['verdict']}" for r in rows), flush=True)
    print(table([json.loads(x) for x in out.read_text().splitlines() if x.strip()]))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
