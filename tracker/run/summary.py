"""A run's figures and exports: errors against a reference, the summary, the export columns.

Joints (T, 7, 3) world metres; errors in mm over the elbows and shoulders (``ARM_JOINTS``).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from tracker.geometry.skeleton import JOINT_NAMES, Joint, Proportions
from tracker.io.config import RecordingConfig
from tracker.run.result import RunResult

ARM_JOINTS = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]


def load_reference(cfg: RecordingConfig, n_frames: int) -> np.ndarray | None:
    """Reference joints (T, 7, 3) world metres from the config's [reference], or None."""
    path = cfg.reference.path
    if path is None:
        return None
    if path.suffix == ".npz":
        with np.load(path) as z:
            ref = np.asarray(z["joints"], dtype=np.float64)
    else:
        from tracker.io.reference import load_reference_trc

        _, names, xyz = load_reference_trc(path, cfg.reference.axes)
        names = list(names)
        ref = np.full((xyz.shape[0], 7, 3), np.nan)
        for j, nm in enumerate(JOINT_NAMES):
            if nm in names:
                ref[:, j] = xyz[:, names.index(nm)]
        ref[:, Joint.NECK] = 0.5 * (ref[:, Joint.R_SHOULDER] + ref[:, Joint.L_SHOULDER])
    out = np.full((n_frames, 7, 3), np.nan)
    m = min(n_frames, ref.shape[0])
    out[:m] = ref[:m]
    return out


def arm_errors_mm(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(T, 7, 3) estimate and reference -> (T, 4) elbow and shoulder errors in mm (NaN missing)."""
    return 1000.0 * np.linalg.norm(est[:, ARM_JOINTS] - ref[:, ARM_JOINTS], axis=-1)


def summarize(result: RunResult, cfg: RecordingConfig) -> dict:
    n = len(result.frames)
    modes = Counter(result.modes)
    flag_counts = Counter(f.split(":")[0] for fl in result.flags for f in set(fl))
    flagged = sum(1 for fl in result.flags if fl)
    s = {
        "recording": cfg.name,
        "frames": n,
        "modes": dict(modes),
        "frames_flagged": flagged,
        "flags": dict(flag_counts),
        "L": round(result.L, 5) if np.isfinite(result.L) else None,
        "height_cm": round(result.L * 180.0, 1) if np.isfinite(result.L) else None,
        "proportions_cm": _props(result.proportions),
        "proportions_default_cm": _props(result.proportions_default),
        # the person's bones as tracked, L * proportions (a detector's keypoints sit inside the
        # joints, so L * 180 cm is the height of a person with the reference proportions, not this one's)
        "bones_cm": ({k: round(v * result.L, 1) for k, v in
                      zip(("forearm", "upper_arm", "shoulder_width"), 100.0 * result.proportions.chain_m()[:3])}
                     if np.isfinite(result.L) else None),
        "eye_neck_offset_m": None if result.neck_offset_m is None else round(result.neck_offset_m, 3),
        "calibration": result.calibration,
        "hand_model": None if result.hand_model is None else result.hand_model.line(),
        "timings_s": {k: round(v, 3) for k, v in result.timings_s.items()},
        "interrupted": result.interrupted,
    }
    ref = load_reference(cfg, n)
    if ref is not None:
        err = {"online": nan_stat(np.nanmedian, arm_errors_mm(result.online, ref))}
        if result.offline is not None:
            err["offline"] = nan_stat(np.nanmedian, arm_errors_mm(result.offline, ref))
        if result.smoothed is not None:
            err["smoothed"] = nan_stat(np.nanmedian, arm_errors_mm(result.smoothed, ref))
        s["median_arm_error_mm"] = {k: None if v is None else round(v, 1) for k, v in err.items()}
    u = uncertain_summary(result, cfg)
    if u is not None:
        s["uncertain"] = u
    return s


def frame_ranges(frames) -> list[tuple[int, int]]:
    """Sorted frame indices -> runs of consecutive frames as (first, last): [31, 32, 33, 70] ->
    [(31, 33), (70, 70)]."""
    f = np.unique(np.asarray(frames, dtype=np.int64).reshape(-1))
    if len(f) == 0:
        return []
    cut = np.flatnonzero(np.diff(f) > 1)
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut, [len(f) - 1]])
    return [(int(f[a]), int(f[b])) for a, b in zip(starts, ends)]


def format_ranges(ranges) -> str:
    """[(31, 35), (70, 70)] -> ``"31-35, 70"``."""
    return ", ".join(f"{a}-{b}" if b != a else f"{a}" for a, b in ranges)


def uncertain_summary(result: RunResult, cfg: RecordingConfig) -> dict | None:
    """The uncertain frames of the offline choice (``result.uncertain``) for the summary: their
    count, their ranges [[first, last], ...] and the thresholds; None without an offline pass."""
    if result.uncertain is None:
        return None
    ranges = frame_ranges(np.flatnonzero(result.uncertain))
    return {"frames": int(np.count_nonzero(result.uncertain)), "ranges": [list(r) for r in ranges],
            "margin_below": cfg.review.uncertain_margin, "distance_m": cfg.review.uncertain_distance_m}


def format_uncertain(u: dict) -> str:
    """``"12 uncertain frames: 31-35, 70-76"`` (``"no uncertain frames"`` when there are none)."""
    if not u["frames"]:
        return "no uncertain frames"
    word = "frame" if u["frames"] == 1 else "frames"
    return f"{u['frames']} uncertain {word}: {format_ranges(u['ranges'])}"


def nan_stat(fn, values: np.ndarray, *args) -> float | None:
    """``fn`` (np.nanmedian, np.nanpercentile, ...) over the finite values, or None when there are none."""
    v = np.asarray(values, dtype=np.float64)
    if not np.isfinite(v).any():
        return None
    return float(fn(v, *args))


def format_mm(v: float | None) -> str:
    return "no estimate" if v is None else f"{v:.1f} mm"


def _props(p: Proportions) -> dict:
    return {"forearm": round(p.forearm_cm, 2), "upper_arm": round(p.upper_arm_cm, 2),
            "shoulder_width": round(p.shoulder_width_cm, 2)}


def format_summary(s: dict) -> str:
    lines = [f"recording {s['recording']}: {s['frames']} frames" + (" (interrupted)" if s["interrupted"] else "")]
    lines.append("  modes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["modes"].items())))
    fl = ", ".join(f"{k} {v}" for k, v in sorted(s["flags"].items())) or "none"
    lines.append(f"  frames flagged: {s['frames_flagged']} ({fl})")
    if s["L"] is not None:
        bones = ""
        if s.get("bones_cm"):
            bones = "; bones " + ", ".join(f"{k.replace('_', ' ')} {v:.1f}" for k, v in s["bones_cm"].items()) + " cm"
        lines.append(f"  L = {s['L']:.4f} (L x 180 cm = {s['height_cm']:.1f} cm{bones})")
    p, d = s["proportions_cm"], s["proportions_default_cm"]
    lines.append("  proportions (cm at L=1): " + ", ".join(f"{k} {p[k]:.2f} (default {d[k]:.2f})" for k in p))
    cal = s.get("calibration") or {}
    if cal.get("line"):
        lines.append("  " + cal["line"])
    if cal.get("scale"):
        lines.append("  scale: " + cal["scale"])
    if s.get("hand_model"):
        lines.append("  " + s["hand_model"])
    if "median_arm_error_mm" in s:
        lines.append("  median elbow/shoulder error vs reference: "
                     + ", ".join(f"{k} {format_mm(v)}" for k, v in s["median_arm_error_mm"].items()))
    if "uncertain" in s:
        u = s["uncertain"]
        lines.append(f"  {format_uncertain(u)} (a pose more than {100 * u['distance_m']:.0f} cm away within margin "
                     f"{u['margin_below']:g})")
    if s.get("hands"):
        lines.append(format_hands(s["hands"]))
    lines += _evaluation_lines(s)
    lines.append("  time: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items()))
    return "\n".join(lines)


def format_hands(h: dict) -> str:
    """One summary line: the hands measured over the wrist-frames seen in both views, and why not."""
    share = "-" if h["share"] is None else f"{100 * h['share']:.1f} %"
    why = ", ".join(f"{k} {v}" for k, v in h["no_hand"].items()) or "none"
    by = ", ".join(f"{k.removeprefix('hand-').replace('stereo', 'centroid')} {v}" for k, v in h["by_source"].items())
    return (f"  hands ({h['method']}): measured on {h['measured']} of {h['wrist_frames']} wrist-frames seen in both "
            f"views ({share}; {by or 'none'}); no hand: {why}")


def _mm(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def _evaluation_lines(s: dict) -> list[str]:
    """The summary's lines for ``run.evaluation.evaluation_summary`` (elbows+shoulders is printed above)."""
    lines = []
    for track, groups in (s.get("median_error_mm") or {}).items():
        lines.append(f"  median error vs reference, {track}: "
                     + ", ".join(f"{g} {_mm(v)}" for g, v in groups.items() if g != "elbows+shoulders") + " mm")
    reproj = s.get("median_reproj_px")
    if reproj:
        lines.append("  median reprojection of the final track: "
                     + ", ".join(f"{v} {'-' if px is None else f'{px:.1f}'} px" for v, px in reproj.items()))
    return lines


def summary_markdown(s: dict) -> str:
    """The run's summary (``summarize`` + ``evaluation_summary``) as a markdown document for the recording."""
    md = [f"# {s['recording']}", ""]
    head = f"**{s['frames']} frames**" + (" (interrupted)" if s.get("interrupted") else "")
    if s.get("L") is not None:
        head += f", L = {s['L']:.4f} (L x 180 cm = {s['height_cm']:.1f} cm)"
    md += [head, ""]
    if s.get("bones_cm"):
        md += ["Bones as tracked: " + ", ".join(f"{k.replace('_', ' ')} {v:.1f} cm" for k, v in s["bones_cm"].items()),
               ""]
    cal = s.get("calibration") or {}
    if cal.get("line"):
        md += [cal["line"][0].upper() + cal["line"][1:] + ".", ""]
    if cal.get("scale"):
        md += ["Scale: " + cal["scale"] + ".", ""]
    if s.get("hand_model"):
        md += [s["hand_model"][0].upper() + s["hand_model"][1:] + ".", ""]
    errs = s.get("median_error_mm")
    if errs:
        groups = list(next(iter(errs.values())))
        md += ["## Error against the reference (median, mm)", "",
               "| track | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
        md += [f"| {t} | " + " | ".join(_mm(g.get(k)) for k in groups) + " |" for t, g in errs.items()]
        md.append("")
    reproj = s.get("median_reproj_px")
    if reproj:
        md += ["## Reprojection of the final track (median over joints, then frames, px)", "",
               "| view | px |", "|---|---|"]
        md += [f"| {v} | {'-' if px is None else f'{px:.1f}'} |" for v, px in reproj.items()]
        md.append("")
    md += ["## Modes", "", "| mode | frames |", "|---|---|"]
    md += [f"| {k} | {v} |" for k, v in sorted(s.get("modes", {}).items())]
    fl = ", ".join(f"{k} {v}" for k, v in sorted(s.get("flags", {}).items())) or "none"
    md += ["", f"Frames flagged: {s.get('frames_flagged', 0)} ({fl})", ""]
    if s.get("hands"):
        md += [format_hands(s["hands"]).strip(), ""]
    if s.get("timings_s"):
        md.append("Time: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items()))
    return "\n".join(md) + "\n"


def result_columns(result: RunResult) -> dict[str, list]:
    """Per-frame export columns of the exported choice: branch, L, residual_m, mode, flags."""
    if result.offline_index is not None:
        cands, idx = result.candidates, result.offline_index
        cols = {"branch": [cands[t].branch[i] if i >= 0 else "" for t, i in enumerate(idx)],
                "L": [float(cands[t].L[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)],
                "residual_m": [float(cands[t].residual[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)]}
    else:
        cols = {k: list(v) for k, v in result.chosen.items()}
    cols["mode"] = list(result.modes)
    cols["flags"] = [";".join(f) for f in result.flags]
    if result.hands is not None and len(result.hands) == len(result.modes):
        # the hand segment (issue 13): the measured hand centres, world metres, beside the joints
        for s, name in enumerate(("RHand", "LHand")):
            for a, axis in enumerate("xyz"):
                cols[f"{name}_{axis}"] = result.hands[:, s, a].astype(np.float64)
    return cols


def export_result(result: RunResult, cfg: RecordingConfig, paths: list[Path]) -> None:
    """Write the final joints (offline + smoothed if run, else online) to each export path."""
    from tracker.io.export import export

    meta = {"recording": cfg.name, "L": result.L, "height_cm": result.L * 180.0,
            "proportions_cm": _props(result.proportions), "up_axis": "+Z",
            "choice": "offline+smoothed" if result.smoothed is not None else "online"}
    cols = result_columns(result)
    columns = {k: (np.asarray(v, dtype=np.float64) if k in ("L", "residual_m") or k.endswith(("_x", "_y", "_z"))
                   else v) for k, v in cols.items()}
    for p in paths:
        export(p, result.frames, result.final, columns=columns, fps=cfg.fps, meta=meta)
