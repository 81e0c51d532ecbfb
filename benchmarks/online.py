"""The online tracker (b) against the final output (c) (issue 12's online target), refinement off and on.

For every semi-real rig of ``benchmarks/semireal.py`` (the same rigs and seeds) and every ordered
real pair of the shared recording (``benchmarks/accuracy.py``'s configs: the pair's two views), in
``all-views`` and ``primary`` mode, runs ``pipeline.run`` (offline pass included) twice: with
``experimental.online_refine=false`` (the raw chosen candidate, the tracker before issue 12's online
part) and ``true`` (the causal per-frame refinement of ``tracker.choose.online_refine``). Reports
(b) and (c) as median elbow and shoulder error in mm against the reference
(``summary.arm_errors_mm``), (b)/(c), the coverage of (b), and the tracking stage's time per
frame (``timings["track"]``, ms: choice + refinement + filter, without reading, measuring, solving).

Run: PYTHONPATH=. .venv/bin/python benchmarks/online.py [--quick] [--no-real]   (one JSON line;
     --quick: semireal.py's 4 quick rigs and 3 real pairs)
     .venv/bin/python benchmarks/online.py --markdown FILE   (the README tables from a saved line)
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from accuracy import CAMS  # noqa: E402
from bench_common import REAL_CONFIG, SHARED  # noqa: E402
from bench_common import machine as _machine  # noqa: E402
from bench_common import round_floats as _round  # noqa: E402
from semireal import rigs  # noqa: E402

from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402
from tracker.synthetic.semireal import load_source, make_semireal, write_semireal  # noqa: E402

MODES = ("all-views", "primary")


def _med(est: np.ndarray, ref: np.ndarray) -> float:
    """Median elbow and shoulder error, mm (NaN when nothing is estimated)."""
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.isfinite(e).any() else float("nan")


def _coverage(est: np.ndarray, ref: np.ndarray) -> float:
    """Share of the frames with a reference where all four arm joints have an estimate."""
    e = summary.arm_errors_mm(est, ref)
    has = np.isfinite(ref[:, summary.ARM_JOINTS]).all(axis=(1, 2))
    return float(np.isfinite(e[has]).all(axis=1).mean()) if has.any() else float("nan")
QUICK_PAIRS = (("cam_01", "cam_04"), ("cam_02", "cam_03"), ("cam_03", "cam_01"))


def _one(cfg_path: Path, overrides: list[str], ref: np.ndarray | None) -> dict:
    """(b), (c), coverage and ms/frame of the tracking stage, refinement off and on."""
    out = {}
    for on in (False, True):
        cfg = load_config(cfg_path, overrides + [f"experimental.online_refine={'true' if on else 'false'}"])
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
        r = ref if ref is not None else summary.load_reference(cfg, len(res.frames))
        n = max(len(res.frames), 1)
        b, c = _med(res.online, r), _med(res.final, r)
        out["on" if on else "off"] = {"b": b, "c": c, "b_over_c": b / c, "coverage_b": _coverage(res.online, r),
                                      "track_ms": 1000.0 * res.timings_s.get("track", 0.0) / n}
    return out


def semireal_rows(quick: bool) -> list[dict]:
    source = load_source(ROOT / "configs" / "pose2sim-balancing.toml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed, rig in rigs(quick):
            rec = make_semireal(source, rig, seed=seed)
            path = write_semireal(rec, Path(tmp) / rig.label, name=f"sr{seed}")
            row = {"rig": rig.label}
            for mode in MODES:
                row[mode] = _one(path, [f"measurements.joints={mode}"], rec.joints)
            rows.append(row)
    return rows


def real_rows(quick: bool) -> list[dict]:
    pairs = QUICK_PAIRS if quick else [(a, b) for a in CAMS for b in CAMS if a != b]
    rows = []
    for a, b in pairs:
        row = {"pair": f"{a}+{b}"}
        for mode in MODES:
            row[mode] = _one(REAL_CONFIG, [f"cameras.primary={a}", f"cameras.stereo={b}",
                                           f'cameras.views=["{a}", "{b}"]', f"measurements.joints={mode}"], None)
        rows.append(row)
    return rows


def _stats(rows: list[dict]) -> dict:
    out = {}
    for mode in MODES:
        for v in ("off", "on"):
            x = np.array([r[mode][v]["b_over_c"] for r in rows])
            b = np.array([r[mode][v]["b"] for r in rows])
            ms = np.array([r[mode][v]["track_ms"] for r in rows])
            out[f"{mode}/{v}"] = {"b_over_c_median": float(np.median(x)), "b_over_c_min": float(np.min(x)),
                                  "b_over_c_max": float(np.max(x)), "b_median_mm": float(np.median(b)),
                                  "track_ms_median": float(np.median(ms))}
    return out


def markdown(d: dict) -> str:
    lines = []
    for key, name in (("semireal", "rig"), ("real", "pair")):
        rows = d.get(key) or []
        if not rows:
            continue
        lines += ["", f"| {name} | all-views (b) before | after | (c) | (b)/(c) before -> after | primary (b) before "
                      "| after | (c) | (b)/(c) before -> after |", "| --- |" + " ---: |" * 8]
        for r in rows:
            cells = []
            for mode in MODES:
                o, n = r[mode]["off"], r[mode]["on"]
                cells += [f"{o['b']:.0f}", f"{n['b']:.0f}", f"{n['c']:.0f}",
                          f"{o['b_over_c']:.2f} -> {n['b_over_c']:.2f}"]
            lines.append(f"| {r[name]} | " + " | ".join(cells) + " |")
        s = d[f"{key}_summary"]
        for mode in MODES:
            o, n = s[f"{mode}/off"], s[f"{mode}/on"]
            lines.append(f"\n{key} {mode}: (b)/(c) median {o['b_over_c_median']:.2f} ({o['b_over_c_min']:.2f}-"
                         f"{o['b_over_c_max']:.2f}) -> {n['b_over_c_median']:.2f} ({n['b_over_c_min']:.2f}-"
                         f"{n['b_over_c_max']:.2f}); tracking stage {o['track_ms_median']:.2f} -> "
                         f"{n['track_ms_median']:.2f} ms/frame (median over the {len(rows)} runs)")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    logging.disable(logging.WARNING)
    if "--markdown" in argv:
        print(markdown(json.loads(Path(argv[argv.index("--markdown") + 1]).read_text())))
        return
    quick = "--quick" in argv
    out = {"machine": _machine(), "date": "2026-12-16", "semireal": semireal_rows(quick)}
    out["semireal_summary"] = _stats(out["semireal"])
    if "--no-real" not in argv and SHARED.exists():
        out["real"] = real_rows(quick)
        out["real_summary"] = _stats(out["real"])
    print(json.dumps(_round(out)))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
