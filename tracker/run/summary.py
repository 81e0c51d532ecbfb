"""A run's figures and exports: errors against a reference, the summary, the export columns.

The summary names each track once: ``online`` (the online tracker's choice), ``offline choice``
(the offline pass's chosen candidates, before smoothing and refinement) and ``final`` (the exported
track, ``RunResult.final``: the offline choice smoothed and refined, or the online track when no
offline pass ran). It leads with the final track's figure (:func:`headline`), and its flags are the
final track's own (:func:`final_flags`).

Joints (T, 7, 3) world metres; errors in mm over the elbows and shoulders (``ARM_JOINTS``).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from tracker.choose.scale_prior import KEYPOINT_HEIGHT_MARGIN
from tracker.geometry.skeleton import JOINT_NAMES, Joint, Proportions
from tracker.io.config import RecordingConfig
from tracker.run.evaluation import TRACK_LABELS
from tracker.run.params import candidate_params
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


#: flags the online tracker sets on its own choice (``choose.online``: warm-up, startup, coast,
#: lost, reinit, no-candidate; ``run.stream``: no-solution, the streaming candidates were empty):
#: they describe the online track. The final track of an offline pass is built from the offline
#: pass's own choice; its flags are the input's, the measurement's, the offline pass's
#: (``choose.fill``: bridged, held, fallback-wide) and :data:`NO_ESTIMATE`.
ONLINE_FLAGS = frozenset({"warm-up", "startup", "coast", "no-candidate", "no-solution", "lost", "reinit"})
#: the summary's flag of a frame in which the final track has no joint estimated
NO_ESTIMATE = "no-estimate"


def estimated_frames(joints: np.ndarray) -> np.ndarray:
    """(T, 7, 3) joints -> (T,) bool: the frame has some joint estimated."""
    return np.isfinite(np.asarray(joints, dtype=np.float64)).any(axis=(1, 2))


def final_flags(result: RunResult) -> list[tuple[str, ...]]:
    """Per frame, the flags that describe the final track (``RunResult.final``): the input's
    (``view-ended:cam1``, ``bad-frame:cam0``, ...), the measurement's, the offline pass's
    (``bridged``, ``held``, ``fallback-wide``), and :data:`NO_ESTIMATE` where it has no joint.
    After an offline pass the online tracker's own flags (:data:`ONLINE_FLAGS`) are left out
    (:func:`online_flags`); without one the final track is the online track and they are its own."""
    offline = result.smoothed is not None
    est = estimated_frames(result.final)
    return [tuple(f for f in fl if not (offline and f in ONLINE_FLAGS)) + (() if e else (NO_ESTIMATE,))
            for fl, e in zip(result.flags, est)]


def online_flags(result: RunResult) -> list[tuple[str, ...]]:
    """Per frame, the online tracker's own flags (:data:`ONLINE_FLAGS`)."""
    return [tuple(f for f in fl if f in ONLINE_FLAGS) for fl in result.flags]


def flag_counts(flags) -> tuple[int, dict[str, int]]:
    """Per-frame flags -> (the frames with any flag, the frames per kind of flag: ``view-ended:cam0``
    and ``view-ended:cam1`` are one ``view-ended``)."""
    kinds = [{f.split(":")[0] for f in fl} for fl in flags]
    return sum(1 for k in kinds if k), dict(Counter(k for ks in kinds for k in ks))


#: an L within this relative distance of the solver's window's end sits at the edge: the data may
#: point beyond the configured height range
L_EDGE_REL = 0.01


def L_window_figures(L: float, cfg: RecordingConfig) -> dict:
    """``L_window``: the L window the configured height range allows (the solver's: the range with
    the keypoints' margin, ``CandidateParams.solver_L_range``), and ``L_at_window_edge``: whether L
    lies within ``L_EDGE_REL`` of an end of it (the person may be outside the range)."""
    lo, hi = candidate_params(cfg).solver_L_range()
    edge = bool(np.isfinite(L) and (L <= lo * (1.0 + L_EDGE_REL) or L >= hi / (1.0 + L_EDGE_REL)))
    return {"L_window": [round(lo, 4), round(hi, 4)], "L_at_window_edge": edge}


def L_edge_line(s: dict) -> str:
    """The summary's line for an L at the edge of its window ("" when it is not)."""
    if not s.get("L_at_window_edge"):
        return ""
    lo, hi = s["L_window"]
    h = s.get("height_range_cm") or ["?", "?"]
    head = (f"L {s['L']:.4f} is at the edge of the window the height range allows (L {lo:.3f}-{hi:.3f}: "
            f"{h[0]:g}-{h[1]:g} cm with the keypoints' margin)")
    fig = (s.get("verdict_detail") or {}).get("figures") or {}
    if fig.get("scale_edge_within_range"):   # the verdict's own triangulation finds the person inside the range
        t = fig["height_cm_triangulated"]
        return (f"{head}; the views' own triangulation points to a person of {t:.0f} cm or up to "
                f"{100 * KEYPOINT_HEIGHT_MARGIN:.0f} % more, which the range admits: the range's end holds L")
    return (f"{head}: this person may be outside the range, so the scale and the bones are doubtful; widen "
            "skeleton.height_min_cm / skeleton.height_max_cm")


def scale_reason(s: dict) -> str:
    """The verdict's clause for an L at the edge of its window ("" when it is not): the height the
    data point to (beyond the window's end, as ``L x 180 cm``) against the configured range."""
    if not s.get("L_at_window_edge"):
        return ""
    lo, hi = s["L_window"]
    h = s.get("height_range_cm") or [float("nan")] * 2
    low = s["L"] <= 0.5 * (lo + hi)
    side = f"below {lo * 180.0:.0f} cm" if low else f"above {hi * 180.0:.0f} cm"
    return (f"the data point to a height {side} (L x 180 cm, at the edge of the solver's window), outside the "
            f"configured {h[0]:g}-{h[1]:g} cm: scale and bones doubtful")


def summarize(result: RunResult, cfg: RecordingConfig) -> dict:
    """The run's summary figures (JSON-able). ``frames_flagged`` and ``flags`` are the final track's
    (:func:`final_flags`); after an offline pass ``online_frames_flagged`` and ``online_flags`` are the
    online tracker's own. The errors against the reference are ``run.evaluation.evaluation_summary``'s."""
    n = len(result.frames)
    offline = result.smoothed is not None
    flagged, counts = flag_counts(final_flags(result))
    # with the person's bones given, L scales those bones: it stands for no height
    height = np.isfinite(result.L) and not cfg.skeleton.known_bones
    s = {
        "recording": cfg.name,
        "frames": n,
        "offline_pass": offline,
        "final_estimated_frames": int(np.count_nonzero(estimated_frames(result.final))),
        "modes": dict(Counter(result.modes)),
        "frames_flagged": flagged,
        "flags": counts,
        "L": round(result.L, 5) if np.isfinite(result.L) else None,
        "known_bones": bool(cfg.skeleton.known_bones),
        "height_cm": round(result.L * 180.0, 1) if height else None,
        # the heights this L stands for, the configured range's quantity: a detector's chain is shorter than
        # the body's, by up to scale_prior.KEYPOINT_HEIGHT_MARGIN (measured on the shared take's OpenPose)
        "height_cm_span": (None if not height else
                           [round(result.L * 180.0, 1), round(result.L * 180.0 * (1.0 + KEYPOINT_HEIGHT_MARGIN), 1)]),
        **L_window_figures(result.L, cfg),
        "height_range_cm": [float(cfg.skeleton.height_min_cm), float(cfg.skeleton.height_max_cm)],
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
        "joints_note": result.joints_note,
        "up_axis": result.up_axis,
    }
    if result.refinement_gate is not None:   # primary mode's held-out gate on the refinement (run.offline._gated)
        s["refinement_gate"] = result.refinement_gate
    if offline:
        s["online_frames_flagged"], s["online_flags"] = flag_counts(online_flags(result))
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


def _uncertain_line(u: dict) -> str:
    """The summary's uncertain-frames line: :func:`format_uncertain` and what "uncertain" means."""
    return (f"{format_uncertain(u)} (a pose more than {100 * u['distance_m']:.0f} cm away within margin "
            f"{u['margin_below']:g})")


def format_uncertain(u: dict) -> str:
    """``"12 uncertain frames: 31-35, 70-76"`` (``"no uncertain frames"`` when there are none)."""
    if not u["frames"]:
        return "no uncertain frames"
    word = "frame" if u["frames"] == 1 else "frames"
    return f"{u['frames']} uncertain {word}: {format_ranges(u['ranges'])}"


def _props(p: Proportions) -> dict:
    return {"forearm": round(p.forearm_cm, 2), "upper_arm": round(p.upper_arm_cm, 2),
            "shoulder_width": round(p.shoulder_width_cm, 2)}


def _final_key(s: dict) -> str:
    """The final track's key in the summary's per-track figures: ``final``, or ``online`` when it is
    the online track (no offline pass: ``run.evaluation.evaluated_tracks`` reports it once)."""
    return "final" if s.get("offline_pass", "final" in (s.get("median_error_mm") or {})) else "online"


def _track_name(s: dict) -> str:
    return "final track" if _final_key(s) == "final" else "final track (the online track: no offline pass)"


def _stat_pair(med: dict, p90: dict, group: str) -> str:
    """``"18.9 mm median, 58.8 mm 90th percentile"`` of one joint group."""
    if med.get(group) is None:
        return "no estimate"
    tail = "" if p90.get(group) is None else f", {p90[group]:.1f} mm 90th percentile"
    return f"{med[group]:.1f} mm median{tail}"


def headline(s: dict) -> str:
    """The summary's first figure, the final track's: its error against the reference where there
    is one (elbows and shoulders, then wrists), else how many frames it has an estimate in."""
    key, n, est = _final_key(s), s["frames"], s.get("final_estimated_frames")
    med = (s.get("median_error_mm") or {}).get(key)
    if med is not None:
        p90 = (s.get("p90_error_mm") or {}).get(key) or {}
        cover = "" if est is None or est == n else f"; estimated in {est} of {n} frames"
        nref = s.get("reference_frames", n)
        of = "" if nref >= n else f" (it has {nref} of the {n} frames)"
        return (f"{_track_name(s)}: elbows/shoulders {_stat_pair(med, p90, 'elbows+shoulders')} vs reference{of}; "
                f"wrists {_stat_pair(med, p90, 'wrists')}{cover}")
    if est is None:
        return f"{_track_name(s)}: no reference to measure its error against"
    if est == 0:
        return f"{_track_name(s)}: no estimate in any of the {n} frames"
    return (f"{_track_name(s)}: estimated in {est} of {n} frames ({100.0 * est / n:.1f} %); "
            "no reference to measure its error against")


def _flags_text(flagged: int, counts: dict, n: int) -> str:
    return f"{flagged} of {n} (" + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none") + ")"


def _flag_lines(s: dict) -> list[str]:
    """``frames flagged, final: ...`` (the final track's own flags) and, after an offline pass,
    ``frames flagged, online: ...`` (the online tracker's own)."""
    n = s["frames"]
    out = [f"frames flagged, {TRACK_LABELS[_final_key(s)]}: "
           + _flags_text(s.get("frames_flagged", 0), s.get("flags") or {}, n)]
    if "online_flags" in s:
        out.append("frames flagged, online: " + _flags_text(s.get("online_frames_flagged", 0), s["online_flags"], n))
    return out


def _scale_lines(s: dict) -> list[str]:
    """L and height (with the tracked bones and where the scale came from), the proportions and
    whether the data identified them."""
    out = []
    if s.get("L") is not None:
        bones = ""
        if s.get("bones_cm"):
            # without the offline pass nothing calibrates the proportions: the bones are the configured ones x L
            which = "bones" if s.get("offline_pass") else "bones at the configured proportions (not measured online)"
            bones = f"; {which} " + ", ".join(f"{k.replace('_', ' ')} {v:.1f}" for k, v in s["bones_cm"].items()) + " cm"
        h = s.get("height_cm_span")
        height = ("skeleton.known_bones: L scales the given bones, it measures no height" if s.get("known_bones") else
                  f"L x 180 cm = {s['height_cm']:.1f} cm" if not h else
                  f"a person of {h[0]:.0f}-{h[1]:.0f} cm: L x 180 cm, or up to {100 * (h[1] / h[0] - 1):.0f} % more "
                  "where the keypoints sit inside the joints")
        out.append(f"L = {s['L']:.4f} ({height}{bones})")
        edge = L_edge_line(s)
        if edge:
            out.append(edge)
    cal = s.get("calibration") or {}
    if cal.get("scale"):
        out.append("scale: " + cal["scale"])
    p, d = s["proportions_cm"], s["proportions_default_cm"]
    out.append("proportions (cm at L=1): " + ", ".join(f"{k} {p[k]:.2f} (default {d[k]:.2f})" for k in p))
    if cal.get("line"):
        out.append(cal["line"])
    return out


def _tracks_in_order(s: dict, figures: dict) -> list[str]:
    """The tracks of ``figures`` (by key), the final one first."""
    key = _final_key(s)
    return ([key] if key in figures else []) + [t for t in figures if t != key]


def depth_line(s: dict) -> str:
    """How well the cameras fix the depth (the verdict's ``depth_sigma_mm``), or ""."""
    depth = ((s.get("verdict_detail") or {}).get("figures") or {}).get("depth_sigma_mm")
    if depth is None:
        return ""
    return (f"depth: the cameras fix the elbows' and shoulders' depth to +-{depth:.0f} mm (1-sigma of their own "
            "triangulation at the keypoints' noise, median)")


#: the track each stage primary mode's held-out gate judges makes (``run.offline._gated``), as its messages say
GATED_TRACK = {"refinement": "refined", "sequence fit": "fitted"}


def refinement_line(s: dict) -> str:
    """The note of a refused last stage (primary mode's held-out gate, ``run.offline._gated``), or ""."""
    g = s.get("refinement_gate") or {}
    if not g.get("refused"):
        return ""
    return (f"{g['stage']} refused: the held-out view {g['view']}'s elbows and shoulders sit farther from the "
            f"{GATED_TRACK[g['stage']]} track's depth than from the smoothed one's (paired t {g['t']:.1f} over "
            f"{g['frames']} frames); the final track is the smoothed one")


def note_lines(s: dict) -> list[str]:
    """The lines under the verdict, printed and in the .rrd's document alike: the depth the cameras
    fix, ``measurements.joints = "auto"``'s choice, a refused last stage, a world up other than +Z."""
    lines = [depth_line(s), s.get("joints_note") or "", refinement_line(s)]
    if s.get("up_axis", "+Z") != "+Z":
        lines.append(f"world up: {s['up_axis']}, as the cameras stand (the .rrd's 3D view and the TRC's axes follow it)")
    return [ln for ln in lines if ln]


def format_summary(s: dict) -> str:
    """The printed summary: the recording, the final track's figure (:func:`headline`), L and the
    proportions, then modes, flags, hands, uncertain frames, the fit per view, the other tracks'
    errors for comparison and the time. One name per track (``run.evaluation.TRACK_LABELS``)."""
    lines = [f"recording {s['recording']}: {s['frames']} frames" + (" (interrupted)" if s["interrupted"] else "")]
    lines.append("  " + headline(s))
    if s.get("verdict"):
        lines.append("  " + s["verdict"])
    lines += ["  " + ln for ln in note_lines(s)]
    lines += ["  " + ln for ln in _scale_lines(s)]
    lines.append("  modes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["modes"].items())))
    lines += ["  " + ln for ln in _flag_lines(s)]
    if s.get("hand_model"):
        lines.append("  " + s["hand_model"])
    if s.get("hands"):
        lines.append(format_hands(s["hands"]))
    if "uncertain" in s:
        lines.append("  " + _uncertain_line(s["uncertain"]))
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
    """The summary's lines for ``run.evaluation.evaluation_summary``: the final track's fit per
    view, the other tracks' elbow/shoulder errors for comparison, then each track's median per joint
    group (the final track's first)."""
    lines = []
    reproj = s.get("median_reproj_px")
    if reproj:
        lines.append("  median reprojection of the final track: "
                     + ", ".join(f"{v} {'no keypoints' if px is None else f'{px:.1f} px'}" for v, px in reproj.items()))
    med, p90 = s.get("median_error_mm") or {}, s.get("p90_error_mm") or {}
    others = _tracks_in_order(s, med)[1:] if _final_key(s) in med else list(med)
    if others:
        lines.append("  for comparison, elbows/shoulders vs reference: " + "; ".join(
            f"{TRACK_LABELS.get(t, t)} {_stat_pair(med[t], p90.get(t) or {}, 'elbows+shoulders')}" for t in others))
    for track in _tracks_in_order(s, med):
        lines.append(f"  median error vs reference, {TRACK_LABELS.get(track, track)}: "
                     + ", ".join(f"{g} {_mm(v)}" for g, v in med[track].items() if g != "elbows+shoulders") + " mm")
    return lines


def summary_markdown(s: dict) -> str:
    """The run's summary (``summarize`` + ``evaluation_summary``) as a markdown document for the
    recording, in the printed summary's order and with its names."""
    md = [f"# {s['recording']}", ""]
    md += [f"**{s['frames']} frames**" + (" (interrupted)" if s.get("interrupted") else ""), ""]
    head = headline(s)
    name, _, rest = head.partition(": ")
    md += [f"**{name[0].upper() + name[1:]}**: {rest}.", ""]
    if s.get("verdict"):
        kind, _, why = s["verdict"].partition(": ")
        md += [f"**Verdict**: {why}.", ""]
    md += [x for ln in note_lines(s) for x in (ln + ".", "")]   # as printed: a config key keeps its case
    for ln in _scale_lines(s):
        md += [ln[0].upper() + ln[1:] + ".", ""]
    md += ["## Modes", "", "| mode | frames |", "|---|---|"]
    md += [f"| {k} | {v} |" for k, v in sorted(s.get("modes", {}).items())]
    md.append("")
    for ln in _flag_lines(s):
        md += [ln[0].upper() + ln[1:] + ".", ""]
    if s.get("hand_model"):
        md += [s["hand_model"][0].upper() + s["hand_model"][1:] + ".", ""]
    if s.get("hands"):
        md += [format_hands(s["hands"]).strip(), ""]
    if "uncertain" in s:
        text = _uncertain_line(s["uncertain"])
        md += [f"{text[0].upper()}{text[1:]}.", ""]
    reproj = s.get("median_reproj_px")
    if reproj:
        md += ["## Reprojection of the final track (median over joints, then frames, px)", "",
               "| view | px |", "|---|---|"]
        md += [f"| {v} | {'-' if px is None else f'{px:.1f}'} |" for v, px in reproj.items()]
        md.append("")
    for key, title in (("median_error_mm", "median"), ("p90_error_mm", "90th percentile")):
        errs = s.get(key)
        if not errs:
            continue
        groups = list(next(iter(errs.values())))
        md += [f"## Error against the reference ({title}, mm)", "",
               "| track | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
        md += [f"| {TRACK_LABELS.get(t, t)} | " + " | ".join(_mm(errs[t].get(k)) for k in groups) + " |"
               for t in _tracks_in_order(s, errs)]
        md.append("")
    if s.get("timings_s"):
        md.append("Time: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items()))
    return "\n".join(md) + "\n"


def result_columns(result: RunResult) -> dict[str, list]:
    """Per-frame export columns of the exported choice: branch, L, residual_m, mode, flags (then the
    hands' centres with the hand segment, and ``sigma_m`` (T, 7) per joint in offline runs)."""
    if result.offline_index is not None:
        cands, idx = result.candidates, result.offline_index
        cols = {"branch": [cands[t].branch[i] if i >= 0 else "" for t, i in enumerate(idx)],
                "L": [float(cands[t].L[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)],
                "residual_m": [float(cands[t].residual[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)]}
    else:
        cols = {k: list(v) for k, v in result.chosen.items()}
    cols["mode"] = list(result.modes)
    cols["flags"] = [";".join(f) for f in final_flags(result)]   # the exported track's own flags
    if result.hands is not None and len(result.hands) == len(result.modes):
        # the hand segment (issue 13): the measured hand centres, world metres, beside the joints
        for s, name in enumerate(("RHand", "LHand")):
            for a, axis in enumerate("xyz"):
                cols[f"{name}_{axis}"] = result.hands[:, s, a].astype(np.float64)
    if result.sigma_m is not None and len(result.sigma_m) == len(result.modes):
        cols["sigma_m"] = np.asarray(result.sigma_m, dtype=np.float64)   # (T, 7) the smoother's 1-sigma per joint
    return cols


def export_result(result: RunResult, cfg: RecordingConfig, paths: list[Path]) -> None:
    """Write the final joints (offline + smoothed if run, else online) to each export path."""
    from tracker.io.export import export

    # with known bones L scales the given bones and stands for no height (as the summary's height_cm)
    meta = {"recording": cfg.name, "L": result.L,
            "height_cm": None if cfg.skeleton.known_bones else result.L * 180.0,
            "proportions_cm": _props(result.proportions), "up_axis": result.up_axis,
            "choice": "final (offline, smoothed and refined)" if result.smoothed is not None else "online",
            "verdict": result.summary.get("verdict")}
    cols = result_columns(result)
    columns = {k: (np.asarray(v, dtype=np.float64) if k in ("L", "residual_m", "sigma_m") or k.endswith(("_x", "_y", "_z"))
                   else v) for k, v in cols.items()}
    for p in paths:
        export(p, result.frames, result.final, columns=columns, fps=cfg.fps, meta=meta)
