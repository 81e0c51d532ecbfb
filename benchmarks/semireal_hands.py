"""Hands mode on the semi-real parallel rigs (issue 13): the wrist measurement replaced by the hand model's.

The semi-real rigs (``benchmarks/semireal.py``'s 10 parallel pairs: real motion, real detector
errors, virtual 6-15 cm stereo pairs at 1.5-4 m) have keypoints, no images, so hands mode's
detector and patch matcher cannot run. ``tracker.synthetic.semireal_hands.draw_hands`` draws
what they would measure: the hand centre 7.8 cm x L beyond the reference wrist along the
forearm, its primary pixel with the rendered scenes' centroid error, its depth from a disparity
error drawn from the patch matcher's errors on the 72 rendered narrow scenes (:data:`SCENES`),
its 1-sigma as the matcher reports it. The drawn measurement is **injected on the benchmark
side**: ``stream.measure_images`` is replaced, for the run, by a function that returns those
hands as the frame's image measures (placed as ``stages.measure_images`` places them: on the wrist
keypoint's ray, or at the hand's own pixel with the hand segment); everything after it (fusion,
candidates, online and offline passes) is the product's.

Variants, primary mode, per rig: **kp** (``wrists = "keypoints"``, the semi-real recording as
written), **hands** (``wrists = "hands"``, ``fuse_keypoint_wrists = true``, the default),
**seg** (the same with ``hand_segment = true``), **auto** (``hand_segment = "auto"``: the run keeps
whichever of the two agrees better with the elbows' and shoulders' own stereo depths,
``tracker.run.hand_model``). Per variant: (b) online, (c) the final output
(elbows and shoulders, median mm against the reference), the wrists against the reference
wrists, coverage of (c); per rig (e) the reprojection-minimising triangulation of the pair's
keypoints and plain DLT, and aniposelib's ``triangulate_optim`` with limb constraints ("optim",
``bench_common.run_aniposelib``) of the same keypoints (the same in every variant).

Run: PYTHONPATH=. .venv/bin/python benchmarks/semireal_hands.py [--rigs 0,3,8] [--variants kp,hands,seg,auto]
     [--hand-seeds K] [--out FILE]   (one JSON line per rig as it finishes, then the summary; 2-7 min per
     rig for the three variants on the loaded 2-core machine; --hand-seeds K: the hands drawn with
     seed rig index + K instead of the index: the same rigs, other draws of the hand model)
     .venv/bin/python benchmarks/semireal_hands.py --markdown FILE   (the README table from the lines)
     .venv/bin/python benchmarks/semireal_hands.py --measure-scenes   (re-measures :data:`SCENES`, ~7 min)
"""

from __future__ import annotations

import contextlib
import dataclasses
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

import semireal  # noqa: E402
from bench_common import fmt, machine, run_aniposelib  # noqa: E402

from tracker.choose.hand_segment import DEFAULT_HAND_CM  # noqa: E402
from tracker.geometry.skeleton import Joint  # noqa: E402
from tracker.geometry.triangulation import triangulate, triangulate_dlt  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.measure.hand_depth import HandDepthParams  # noqa: E402
from tracker.run import pipeline, stream, summary  # noqa: E402
from tracker.run.stages import ImageMeasures  # noqa: E402
from tracker.synthetic.semireal import make_semireal, write_semireal  # noqa: E402
from tracker.synthetic.semireal_hands import HandErrors, draw_hands  # noqa: E402

VARIANTS = {
    "kp": ("measurements.wrists=keypoints",),
    "hands": ("measurements.wrists=hands", "experimental.hand_segment=false", "experimental.fuse_keypoint_wrists=true"),
    "seg": ("measurements.wrists=hands", "experimental.hand_segment=true", "experimental.fuse_keypoint_wrists=true"),
    "auto": ("measurements.wrists=hands", "experimental.hand_segment=auto", "experimental.fuse_keypoint_wrists=true"),
}
J = summary.ARM_JOINTS
WRISTS = [Joint.R_WRIST, Joint.L_WRIST]

#: The patch matcher on the rendered narrow scenes (``tracker.synthetic.hand_scene``, 1280x720,
#: f = 1000 px; ``benchmarks/hand_scenes.measure_scene``, as ``benchmarks/hand_depth.py --only
#: scenes`` runs it), 2026-12-16, made by ``benchmarks/semireal_hands.py --measure-scenes``:
#: (baseline cm, distance m, seed, signed disparity error px, the matcher's disparity 1-sigma px,
#: the primary centroid's error along / across the forearm, mm in the hand's plane).
#: 72 scenes, all measured: median |error| 0.086 px, p90 0.36 px, median |error| / sigma 0.68.
SCENES = (
    (6, 1.5, 0, -0.0511, 0.0924, 31.3, -0.7),
    (6, 1.5, 1, -0.1046, 0.0832, 32.5, -3.4),
    (6, 1.5, 2, 0.2097, 0.0827, 18.3, 0.8),
    (6, 1.5, 3, 0.5421, 0.0446, 32.4, -3.5),
    (6, 1.5, 4, 0.0211, 0.1207, 32.0, -4.3),
    (6, 1.5, 5, 0.0484, 0.0896, 34.3, -2.3),
    (6, 1.5, 6, 0.0897, 0.1019, 30.5, -1.5),
    (6, 1.5, 7, -0.0329, 0.0881, 23.0, 19.3),
    (6, 2.5, 0, 0.0072, 0.0752, 31.0, -0.6),
    (6, 2.5, 1, 0.1286, 0.1087, 30.9, -3.3),
    (6, 2.5, 2, 0.5106, 0.0897, 19.4, -0.7),
    (6, 2.5, 3, -0.0179, 0.0495, 32.0, -4.1),
    (6, 2.5, 4, 0.2015, 0.1245, 31.7, -4.3),
    (6, 2.5, 5, 0.1168, 0.0877, 34.2, -2.1),
    (6, 2.5, 6, -0.0042, 0.1217, 30.5, -1.5),
    (6, 2.5, 7, 0.0095, 0.1234, 31.5, -4.3),
    (6, 4.0, 0, 0.1329, 0.1184, 30.7, -0.4),
    (6, 4.0, 1, 0.0302, 0.1498, 30.7, -2.9),
    (6, 4.0, 2, 0.2862, 0.1105, 20.2, -2.0),
    (6, 4.0, 3, 0.0141, 0.0663, 31.4, -3.9),
    (6, 4.0, 4, 0.0147, 0.1700, 32.3, -4.8),
    (6, 4.0, 5, 0.1346, 0.1655, 36.2, -2.5),
    (6, 4.0, 6, 0.2220, 0.1943, 31.4, -1.4),
    (6, 4.0, 7, -0.0003, 0.1622, 25.2, 14.2),
    (10, 1.5, 0, 0.1070, 0.0919, 31.6, -0.9),
    (10, 1.5, 1, 0.1135, 0.0870, 32.2, -3.2),
    (10, 1.5, 2, 0.2582, 0.1055, 18.5, 0.8),
    (10, 1.5, 3, 0.0046, 0.0677, 32.2, -3.5),
    (10, 1.5, 4, -0.0961, 0.1278, 32.5, -4.4),
    (10, 1.5, 5, 0.0973, 0.0993, 34.4, -2.2),
    (10, 1.5, 6, -0.0547, 0.1159, 30.3, -1.3),
    (10, 1.5, 7, 0.0203, 0.1026, 23.1, 19.2),
    (10, 2.5, 0, 0.0091, 0.0861, 30.8, -0.4),
    (10, 2.5, 1, 0.0811, 0.0985, 31.1, -3.5),
    (10, 2.5, 2, 0.4495, 0.1071, 19.7, -0.5),
    (10, 2.5, 3, -0.0248, 0.0600, 32.2, -3.8),
    (10, 2.5, 4, 0.0866, 0.1353, 32.3, -4.1),
    (10, 2.5, 5, 0.2201, 0.1004, 34.1, -2.3),
    (10, 2.5, 6, 0.0286, 0.1353, 30.6, -1.1),
    (10, 2.5, 7, 0.0355, 0.1407, 31.8, -4.0),
    (10, 4.0, 0, -0.1037, 0.1336, 30.0, -0.5),
    (10, 4.0, 1, 0.0050, 0.1587, 30.7, -3.1),
    (10, 4.0, 2, 0.5470, 0.1216, 19.8, -1.7),
    (10, 4.0, 3, 0.0198, 0.0655, 32.6, -4.5),
    (10, 4.0, 4, -0.1903, 0.1761, 32.0, -4.4),
    (10, 4.0, 5, 0.2414, 0.1326, 36.0, -4.0),
    (10, 4.0, 6, 0.1087, 0.2242, 30.6, -1.3),
    (10, 4.0, 7, 0.0450, 0.1693, 32.5, -6.1),
    (15, 1.5, 0, -0.0227, 0.1110, 31.4, -0.9),
    (15, 1.5, 1, 0.0538, 0.1164, 32.3, -3.3),
    (15, 1.5, 2, 0.0143, 0.1242, 18.7, 0.8),
    (15, 1.5, 3, 0.5400, 0.0684, 32.5, -3.8),
    (15, 1.5, 4, 0.1000, 0.1375, 32.4, -4.4),
    (15, 1.5, 5, 0.0832, 0.1119, 33.9, -2.0),
    (15, 1.5, 6, -0.2344, 0.1322, 30.6, -1.2),
    (15, 1.5, 7, -0.1227, 0.1364, 23.5, 18.1),
    (15, 2.5, 0, -0.0101, 0.0979, 30.9, -0.6),
    (15, 2.5, 1, 0.0821, 0.1122, 30.8, -3.5),
    (15, 2.5, 2, 0.3643, 0.1185, 19.7, -0.3),
    (15, 2.5, 3, -0.0438, 0.0682, 32.9, -3.7),
    (15, 2.5, 4, 0.0717, 0.1290, 31.8, -4.1),
    (15, 2.5, 5, 0.3464, 0.1144, 33.8, -2.1),
    (15, 2.5, 6, -0.0853, 0.1694, 31.0, -1.1),
    (15, 2.5, 7, 0.0134, 0.1578, 31.9, -4.5),
    (15, 4.0, 0, 0.0727, 0.1311, 31.0, -0.5),
    (15, 4.0, 1, 0.0351, 0.1434, 29.2, -3.6),
    (15, 4.0, 2, 0.5252, 0.1354, 20.1, -2.4),
    (15, 4.0, 3, 0.0255, 0.0725, 32.2, -3.8),
    (15, 4.0, 4, 0.0893, 0.1759, 32.5, -4.5),
    (15, 4.0, 5, 0.2439, 0.1887, 37.0, -2.3),
    (15, 4.0, 6, 0.2028, 0.2495, 29.9, -1.1),
    (15, 4.0, 7, 1.4906, 0.2173, 24.3, 17.1),
)


def scene_errors() -> HandErrors:
    return HandErrors.from_rows(SCENES)


def measure_scenes() -> None:
    """Re-measure :data:`SCENES` (prints the rows)."""
    from hand_scenes import measure_scene  # noqa: PLC0415

    from tracker.synthetic.hand_scene import HandSceneSpec  # noqa: PLC0415

    for b in (0.06, 0.10, 0.15):
        for D in (1.5, 2.5, 4.0):
            for s in range(8):
                r = measure_scene(HandSceneSpec(baseline_m=b, distance_m=D), s)
                print(f"    ({round(100 * b)}, {D:.1f}, {s}, {r['patch_err_px']:.4f}, {r['patch_std_px']:.4f}, "
                      f"{1000 * r['centroid_2d_along_m']:.1f}, {1000 * r['centroid_2d_across_m']:.1f}),", flush=True)


def injected_measure(hands, segment: bool):
    """A stand-in for ``tracker.run.stages.measure_images`` that measures the hands from ``hands``
    (a ``SemiRealHands``) instead of images; ``measure_keypoints`` then makes the frame's
    measurement of them, as in the product."""

    def measure_images(rec, t, kp, images, flags, detections):
        P, S = rec.cfg.cameras.primary, rec.cfg.cameras.stereo
        uv = {v: kp[v][0] for v in rec.views}
        wrists, wstd = hands.wrists_override(t, rec.cameras[P], uv[P][[0, 5]], segment=segment is True)
        # "auto" (run.hand_model): the same hands at their own pixels too, as stages.measure_images keeps them
        seg_hands = hands.wrists_override(t, rec.cameras[P], uv[P][[0, 5]], segment=True) if segment == "auto" else None
        outcomes = tuple("ok:hand-patch" if np.all(np.isfinite(wrists[s])) else "semireal:none" for s in range(2)
                         if np.all(np.isfinite(uv[P][5 * s])) and np.all(np.isfinite(uv[S][5 * s])))
        if segment is True:
            flags += [f"hand-segment-combined:{side}" for s, side in enumerate(("right", "left"))
                      if np.all(np.isfinite(wrists[s])) and not np.all(np.isfinite(uv[P][[0, 5][s]]))]
        return ImageMeasures(wrists, wstd, None, None, ("wrists:semireal-hand-model",), seg_hands, outcomes)

    return measure_images


@contextlib.contextmanager
def injecting(hands, segment: bool):
    orig = stream.measure_images
    stream.measure_images = injected_measure(hands, segment)
    try:
        yield
    finally:
        stream.measure_images = orig


def _med(e: np.ndarray) -> float:
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


def variant_config(cfg_path: Path, variant: str):
    """The rig's config in primary mode with the variant's measurement settings. The hands variants
    are set after the config is read: the config (rightly) refuses hands mode without videos, and
    here the hands come from :func:`injected_measure`."""
    cfg = load_config(cfg_path, ["measurements.joints=primary"])
    # every key of VARIANTS is a field of cfg.measurements (wrists; the switches hand_segment and
    # fuse_keypoint_wrists, which a config sets in [experimental])
    kv = dict(o.split(".", 1)[1].split("=") for o in VARIANTS[variant])
    val = {k: (v == "true") if v in ("true", "false") else v for k, v in kv.items()}
    return dataclasses.replace(cfg, measurements=dataclasses.replace(cfg.measurements, **val))


def run_variant(cfg_path: Path, variant: str, hands) -> dict:
    cfg = variant_config(cfg_path, variant)
    t0 = time.perf_counter()
    ctx = injecting(hands, cfg.measurements.hand_segment) if variant != "kp" else contextlib.nullcontext()
    with ctx:
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
    ref = summary.load_reference(cfg, len(res.frames))
    has_ref = np.all(np.isfinite(ref[:, J]), axis=(1, 2))
    out = {"b_online": _med(summary.arm_errors_mm(res.online, ref)),
           "c_final": _med(summary.arm_errors_mm(res.final, ref)),
           "wrists_mm": _med(1000 * np.linalg.norm(res.final[:, WRISTS] - ref[:, WRISTS], axis=-1)),
           "coverage_c": float(np.mean(np.all(np.isfinite(res.final[has_ref][:, J]), axis=(1, 2)))),
           "L": float(res.L), "time_s": round(time.perf_counter() - t0, 1)}
    if res.hand_model is not None:   # "auto": which model the run kept, and the two agreements
        out["hand_model"] = res.hand_model.model
        out["agreement"] = res.hand_model.agreement
        out["hand_weight"] = res.hand_model.hand_weight
    if getattr(res, "hands", None) is not None:
        out["hands_mm"] = _med(1000 * np.linalg.norm(res.hands - hands.centres[: len(res.frames)], axis=-1))
    return out


def run_rig(seed: int, rig, source, folder: Path, variants, hand_seed: int | None = None) -> dict:
    """One rig: its recording (seeded ``seed``), the hands drawn with ``hand_seed`` (default ``seed``), the variants."""
    rec = make_semireal(source, rig, seed=seed)
    cfg_path = write_semireal(rec, folder / rig.label, name=f"sr{seed}")
    hands = draw_hands(rec.cameras, rec.joints, rec.uv_px[0][:, [0, 5]], rig.baseline_m, scene_errors(),
                       hand_cm=DEFAULT_HAND_CM, std_floor_m=HandDepthParams().wrist_std_floor_m,
                       seed=seed if hand_seed is None else hand_seed)
    pair = list(rec.cameras)
    uv = rec.uv_px[:, :, [1, 2, 3, 4]]       # elbows and shoulders (KEYPOINT_NAMES order)
    ref = rec.joints
    tri = np.full_like(ref, np.nan)
    dlt = np.full_like(ref, np.nan)
    tri[:, J], dlt[:, J] = triangulate(pair, uv), triangulate_dlt(pair, uv)
    dz = np.abs(hands.depth_m - pair[0].depth(hands.centres))
    row = {"rig": rig.label, "seed": seed, "hand_seed": seed if hand_seed is None else hand_seed, "e_reproj": _med(summary.arm_errors_mm(tri, ref)),
           "dlt": _med(summary.arm_errors_mm(dlt, ref)), "hand_m": hands.hand_m,
           "hand_coverage": float(np.mean(np.isfinite(hands.depth_m))),
           "hand_depth_err_mm": 1000 * _med(dz), "hand_std_mm": 1000 * _med(hands.depth_std_m),
           "hand_disp_err_px": _med(np.abs(hands.disparity_err_px))}
    for v in variants:
        row[v] = run_variant(cfg_path, v, hands)
        row[v]["c_over_e"] = row[v]["c_final"] / row["e_reproj"]
    ani = run_aniposelib([(cfg_path.parent / "calibration.toml", [c.name for c in pair], rec.uv_px[:, :, :6], [(0, 1)])])
    if isinstance(ani, str):
        row["optim_note"] = ani
    else:
        est = np.full_like(ref, np.nan)
        est[:, :6] = ani[0]["optim_0"]
        row["optim"] = _med(summary.arm_errors_mm(est, ref))
        for v in variants:
            row[v]["c_over_optim"] = row[v]["c_final"] / row["optim"]
    return row


def summarize(rows: list[dict], variants) -> dict:
    out = {}
    for v in variants:
        r = np.array([x[v]["c_over_e"] for x in rows if v in x])
        if r.size:
            out[v] = {"rigs": int(r.size), "median_c_over_e": float(np.median(r)), "max_c_over_e": float(r.max()),
                      "rigs_over_0.8": int(np.sum(r > 0.8))}
    return out


def markdown(lines: list[dict]) -> str:
    rows = sorted((x for x in lines if "rig" in x), key=lambda x: x["seed"])
    variants = [v for v in VARIANTS if any(v in x for x in rows)]
    hdr = ("| rig | hand depth err mm (1-sigma) | (e) | DLT | optim | " + " | ".join(f"(c) {v}" for v in variants) + " | "
           + " | ".join(f"(c)/(e) {v}" for v in variants) + " | " + " | ".join(f"wrists {v}" for v in variants)
           + " | " + " | ".join(f"(b) {v}" for v in variants) + " |")
    out = [hdr, "|---" * (5 + 4 * len(variants)) + "|"]
    for x in rows:
        out.append(f"| {x['rig']} | {x['hand_depth_err_mm']:.1f} ({x['hand_std_mm']:.0f}) | {x['e_reproj']:.0f} | "
                   f"{x['dlt']:.0f} | {fmt(x.get('optim'), '.0f')} | "
                   + " | ".join(fmt(x.get(v, {}).get("c_final"), ".0f") for v in variants) + " | "
                   + " | ".join(fmt(x.get(v, {}).get("c_over_e"), ".2f") for v in variants) + " | "
                   + " | ".join(fmt(x.get(v, {}).get("wrists_mm"), ".0f") for v in variants) + " | "
                   + " | ".join(fmt(x.get(v, {}).get("b_online"), ".0f") for v in variants) + " |")
    s = summarize(rows, variants)
    out.append("")
    for v, d in s.items():
        wr = np.median([x[v]["wrists_mm"] / x["kp"]["wrists_mm"] for x in rows if v in x and "kp" in x])
        opt = [x[v]["c_over_optim"] for x in rows if "c_over_optim" in x.get(v, {})]
        out.append(f"- {v}: (c)/(e) median {d['median_c_over_e']:.2f}, max {d['max_c_over_e']:.2f}, "
                   f"above 0.8 on {d['rigs_over_0.8']} of {d['rigs']} rigs; wrists / kp's median {wr:.2f}"
                   + (f"; (c)/optim median {np.median(opt):.2f}" if opt else ""))
    return "\n".join(out)


def main(argv: list[str]) -> None:
    if "--markdown" in argv:
        text = Path(argv[argv.index("--markdown") + 1]).read_text().splitlines()
        print(markdown([json.loads(t) for t in text if t.strip()]))
        return
    if "--measure-scenes" in argv:
        measure_scenes()
        return
    logging.basicConfig(level=logging.ERROR)
    par = [r for r in semireal.rigs() if not r[1].wide]
    if "--rigs" in argv:
        want = [int(i) for i in argv[argv.index("--rigs") + 1].split(",")]
        par = [r for r in par if r[0] in want]
    variants = argv[argv.index("--variants") + 1].split(",") if "--variants" in argv else list(VARIANTS)
    # --hand-seeds K: the hands drawn with seed (rig index + K): the same rigs, other draws of the hand model
    offset = int(argv[argv.index("--hand-seeds") + 1]) if "--hand-seeds" in argv else None
    dest = open(argv[argv.index("--out") + 1], "a") if "--out" in argv else None  # noqa: SIM115
    source = semireal.load_source(semireal.SOURCE)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed, rig in par:
            rows.append(run_rig(seed, rig, source, Path(tmp), variants, None if offset is None else seed + offset))
            line = json.dumps(rows[-1])
            print(line, flush=True)
            if dest:
                dest.write(line + "\n")
                dest.flush()
    tail = json.dumps({"summary": summarize(rows, variants), "machine": machine(), "date": time.strftime("%Y-%m-%d")})
    print(tail)
    if dest:
        dest.write(tail + "\n")
        dest.close()


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
