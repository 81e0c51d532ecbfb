"""The run's verdict on itself, from the data alone: consistent, doubtful (why) or failed (why).

No reference is used. Each check compares the final track with something the run measured and
the track was not fitted to, or with what the configuration promised:

- **scale**: L at the edge of the window the height range allows: the person may be outside the
  range (doubtful; the height the data point to is named).
- **the views agree**: the views' own triangulation of their keypoints misses them, median over
  the frames, by more than ``FIT_MIN_IMAGE_SHARE`` of the image (twice a detector's largest
  errors): the keypoints of the views do not meet in 3D, so the calibration, the views' names or
  their synchronisation do not match the recording (failed; nothing the track does can fix it).
- **coverage**: the share of the frames with keypoints that the final track estimates
  (doubtful under ``COVERAGE_DOUBTFUL``, failed under ``COVERAGE_FAILED``); where no frame's
  keypoints are seen by two views, failed when nothing is estimated, else doubtful.
- **fit**: per frame, the final track's reprojection in the views the mode fits (all-views: every
  view; primary: the primary view), against the views' own reprojection-minimising triangulation
  of the same keypoints (the least any 3D point can miss them by). A frame missing them by more
  than ``FIT_FAILED_RATIO`` times that (and ``FIT_MIN_IMAGE_SHARE`` of the image) is failed; the
  run is doubtful when more than ``DOUBTFUL_SHARE`` of its frames are, failed beyond ``FAILED_SHARE``.
- **held-out view** (primary mode): the stereo view's elbows and shoulders, which primary mode's
  estimate does not use (but for its gate on the last stage, ``choose.held_out_gate``): their
  triangulated depth against the final track's, in that triangulation's own depth sigma
  (:func:`depth_bias`; doubtful beyond ``HELD_OUT_Q_DOUBTFUL``), and a gross miss of their keypoints
  (failed beyond ``HELD_OUT_FAILED_RATIO``).
- **geometry** (primary mode): doubtful on views that see the person more than
  ``run.fit_setup.FIT_MAX_VERGENCE_DEG`` apart, whose own triangulation one view's rays lose to.

The thresholds, and what they give on the benchmark sets: benchmarks/README.md, "Issue 26".
Pure: arrays and cameras in, a :class:`Verdict` out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

from tracker.choose.proportions import bone_lengths
from tracker.geometry.camera import Camera, widest_pair_at_track
from tracker.geometry.skeleton import Joint
from tracker.geometry.triangulation import triangulate
from tracker.run.evaluation import reproject
from tracker.run.summary import ARM_JOINTS, frame_ranges

CONSISTENT, DOUBTFUL, FAILED = "consistent", "doubtful", "failed"
_RANK = {CONSISTENT: 0, DOUBTFUL: 1, FAILED: 2}
#: coverage: the share of frames with keypoints in two views that the final track estimates
COVERAGE_DOUBTFUL, COVERAGE_FAILED = 0.9, 0.5
#: fit: a frame whose final track misses its keypoints by this many times the views' own
#: triangulation (per frame, median over the joints), and by at least FIT_MIN_IMAGE_SHARE of the
#: fitted views' longest image side, is failed (a detector's errors reach 2.3 % of it)
FIT_FAILED_RATIO, FIT_MIN_IMAGE_SHARE = 15.0, 0.04
#: the run is failed (doubtful) when more than FAILED_SHARE (DOUBTFUL_SHARE) of its frames are failed;
#: the frames themselves are listed in the verdict's ranges either way
FAILED_SHARE, DOUBTFUL_SHARE = 0.25, 0.05
#: held-out view (primary): the run fails when the stereo view's elbows and shoulders miss the final track
#: by this many times the triangulation's own miss (median); it is doubtful when their depths sit more
#: than HELD_OUT_Q_DOUBTFUL of the triangulation's depth sigmas from the track's (median), and a frame
#: beyond HELD_OUT_Q_FRAME is listed
HELD_OUT_FAILED_RATIO, HELD_OUT_Q_DOUBTFUL, HELD_OUT_Q_FRAME = 20.0, 2.5, 6.0
#: scale: an L within this relative distance of its window's end is doubtful when the views' own
#: triangulation points to a height span beyond the configured range on that side
L_NEAR_EDGE_REL = 0.03
#: a triangulated height above this (cm: 30 m, no person; a narrow rig's depth noise gives at most 2x)
#: is a calibration whose translations are millimetres (a 6 cm pair written as 60 passes the rig-span
#: check: the shared-take-like synthetic person measured 1845 m, and nothing named the units)
MM_CALIBRATION_CM = 3000.0
#: what a frame range of each kind means, for its event in the recording
VERDICT_RANGE_WHY = {FAILED: "the final track misses the keypoints far beyond the views' own triangulation",
                     DOUBTFUL: "the held-out view's elbows and shoulders disagree with the final track's depth"}
#: the four inner joints (elbows, shoulders), as the summary's errors
INNER = tuple(ARM_JOINTS)
#: the six keypoint joints (wrists, elbows, shoulders)
KEYPOINT_JOINTS = (Joint.R_WRIST, Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW, Joint.L_WRIST)


@dataclass(frozen=True)
class Verdict:
    """kind : ``consistent``, ``doubtful`` or ``failed``; reasons : one short clause per finding that
    is not consistent (worst first); ranges : (first, last, kind) frame ranges that are not
    consistent (frame indices of the recording); figures : the measured figures (JSON-able)."""

    kind: str
    reasons: tuple[str, ...] = ()
    ranges: tuple[tuple[int, int, str], ...] = ()
    figures: dict | None = None

    def line(self) -> str:
        """``verdict: consistent``, ``verdict: doubtful (a; b)`` or ``verdict: failed (a; b)``."""
        return f"verdict: {self.kind}" + (f" ({'; '.join(self.reasons)})" if self.reasons else "")

    def as_dict(self) -> dict:
        return {"kind": self.kind, "line": self.line(), "reasons": list(self.reasons),
                "ranges": [[a, b, k] for a, b, k in self.ranges], "figures": self.figures or {}}


@dataclass(frozen=True, eq=False)
class Triangulated:
    """The views' own triangulation of a run's keypoints, made once per run and shared by primary mode's
    gate on the offline pass's last stage (``run.offline._gated``) and the verdict's checks.

    cams : the V views' cameras; uv : (T, V, 7, 2) raw pixels, NaN unseen; tri : (T, 7, 3) world metres,
    each frame's six keypoint joints (``geometry.triangulation.triangulate``; NaN where fewer than two
    views see one, and for N); view : the index of the view along whose axis ``per_px`` (T, 4), the
    elbows' and shoulders' depth 1-sigma at 1 px of noise (metres, :func:`depth_sigma_per_px`), is taken."""

    cams: tuple[Camera, ...]
    uv: np.ndarray
    tri: np.ndarray
    per_px: np.ndarray
    view: int

    @cached_property
    def miss_px(self) -> np.ndarray:
        """(T, V, 7) px: each keypoint's distance to the reprojection of its triangulation (NaN: either missing)."""
        return np.linalg.norm(reproject(self.cams, self.tri) - np.asarray(self.uv, dtype=np.float64), axis=-1)


def triangulated(cameras: Sequence[Camera], uv_px: np.ndarray, view: int) -> Triangulated:
    """:class:`Triangulated` of the keypoints ``uv_px`` (T, V, 7, 2) seen by ``cameras``, depth sigmas along
    the ``view``-th camera's axis."""
    cams, uv = tuple(cameras), np.asarray(uv_px)
    tri = np.full((uv.shape[0], 7, 3), np.nan)
    J = list(KEYPOINT_JOINTS)
    if uv.shape[0] and len(cams) >= 2:
        tri[:, J] = triangulate(list(cams), np.moveaxis(np.asarray(uv[:, :, J], dtype=np.float64), 1, 0))
    return Triangulated(cams, uv, tri, depth_sigma_per_px(cams, uv, tri, cams[view].forward), view)


def triangulation_misses_px(views: Triangulated, joints: Sequence[int] = KEYPOINT_JOINTS) -> np.ndarray:
    """(T,) per frame how far the views' own triangulation misses the keypoints: the median over the
    ``joints`` and views that see them of ``views.miss_px`` (NaN: fewer than two views see any joint).
    The least any 3D point misses them by."""
    J = list(joints)
    seen2 = np.isfinite(views.tri[:, J]).all(axis=-1)                # (T, J) a triangulation exists
    d_tri = views.miss_px[:, :, J]                                   # (T, V, J)
    return _masked_median(d_tri, np.isfinite(d_tri) & seen2[:, None, :])


def _masked_median(d: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(T, V, J) -> (T,) median over the entries of ``mask`` (NaN where none)."""
    a = np.where(mask, d, np.nan).reshape(d.shape[0], -1)
    out = np.full(d.shape[0], np.nan)
    ok = mask.reshape(d.shape[0], -1).any(axis=1)
    out[ok] = np.nanmedian(a[ok], axis=1)
    return out


def _ranges(frames: np.ndarray, bad: np.ndarray, kind: str) -> list[tuple[int, int, str]]:
    """The frames where ``bad`` (T,) is True as runs (first frame, last frame, kind) (``summary.frame_ranges``)."""
    return [(a, b, kind) for a, b in frame_ranges(frames[np.asarray(bad, dtype=bool)])]


def _ratio_check(frames, miss, floor, *, what: str, failed_ratio: float, min_px: float
                 ) -> tuple[str, str, list, dict]:
    """A per-frame miss (T,) against its ``floor`` (T,) (the triangulation's miss, at least the configured
    pixel noise): a frame is failed beyond ``failed_ratio`` x its floor and ``min_px``; the run is
    failed (doubtful) when more than ``FAILED_SHARE`` (``DOUBTFUL_SHARE``) of its frames are.
    Returns (kind, reason, failed frame ranges, figures)."""
    ok = np.isfinite(miss) & np.isfinite(floor)
    if not ok.any():
        return CONSISTENT, "", [], {"median_px": None, "floor_px": None}
    failed = ok & (miss > failed_ratio * floor) & (miss > min_px)
    share = float(failed[ok].mean())
    figures = {"median_px": _r(np.median(miss[ok])), "floor_px": _r(np.median(floor[ok])), "failed_share": _r(share)}
    ranges = _ranges(frames, failed, FAILED)
    why = (f"{what} miss their keypoints by more than {failed_ratio:g} x the views' own triangulation on "
           f"{100 * share:.0f} % of the frames")
    if share > FAILED_SHARE:
        return FAILED, why, ranges, figures
    if share > DOUBTFUL_SHARE:
        return DOUBTFUL, why, ranges, figures
    return CONSISTENT, "", ranges, figures


def _r(v: float) -> float:
    return round(float(v), 3)


def judge(frames: np.ndarray, final: np.ndarray, uv_px: np.ndarray, cameras: Sequence[Camera], *,
          fit_views: Sequence[int], held_out: int | None, primary_mode: bool, pixel_noise_px: float,
          scale_line: str = "", max_vergence_deg: float = 20.0, chain_m_at_L1: float | None = None,
          height_margin: float = 0.15, scale: tuple | None = None, bridges: Sequence[tuple[int, int]] = (),
          max_gap_frames: int | None = None, tri: Triangulated | None = None) -> Verdict:
    """The verdict of one run (the module docstring's checks).

    frames : (T,) frame indices; final : (T, 7, 3) world metres, NaN = none; uv_px : (T, V, 7, 2)
    raw pixels of the V ``cameras``; fit_views : the views (indices) the mode fits, the primary
    first; held_out : the view whose inner joints the estimate does not use (primary mode's stereo
    view) or None; pixel_noise_px : the configured keypoint noise (the floor of every pixel
    comparison); scale_line : :func:`run.summary.scale_reason` ("" when L is inside its window);
    max_vergence_deg : primary mode's geometry check (``run.fit_setup.FIT_MAX_VERGENCE_DEG``);
    chain_m_at_L1 : the run's keypoint chain (2 forearms, 2 upper arms, the shoulder width) at L = 1,
    metres: the held-out clause then names the height the views' own triangulation points to,
    ``L x 180 cm`` to ``height_margin`` more (None: it does not). scale : (L, (L_lo, L_hi) the
    solver's window, (min_cm, max_cm) the configured range) for :func:`_near_edge` (None: not checked).
    bridges : the final track's runs of frames (first, last) estimated with no measurement of their own
    (``bridged``, ``held``): one longer than ``max_gap_frames`` (the gap after which the online tracker
    restarts) is doubtful. tri : :func:`triangulated` of ``uv_px`` along ``fit_views[0]`` (made here when None).
    """
    frames = np.asarray(frames).reshape(-1)
    cams = list(cameras)
    found: list[tuple[str, str]] = []
    ranges: list[tuple[int, int, str]] = []
    views = triangulated(cams, uv_px, fit_views[0]) if tri is None else tri
    tri = views.tri
    tri_all = triangulation_misses_px(views)
    need = np.isfinite(tri_all)                      # frames whose keypoints two views see
    est = np.isfinite(final).all(axis=2).any(axis=1)
    # with no frame two views see, nothing measured checks the track: its share of every frame
    share = float(est[need].mean()) if need.any() else float(est.mean()) if len(est) else 0.0
    figures: dict = {"estimated_share": _r(share)}
    if not need.any():
        found.append(_unchecked(share))
    if scale_line:   # the height the views' own triangulation points to, beside the window's end
        clause = _height_clause(tri, chain_m_at_L1, height_margin, figures, "the views'")
        h = figures.get("height_cm_triangulated")
        if h is not None and scale is not None and not _beyond(h, height_margin, scale[2]):
            figures["scale_edge_within_range"] = True   # held by the window's end, but the data do not contradict it
        else:
            found.append((DOUBTFUL, scale_line + clause))
    elif scale is not None and chain_m_at_L1 is not None:
        found += _near_edge(tri, chain_m_at_L1, height_margin, scale, figures)
    if need.any():
        found += _views_agree(cams, tri_all[need], figures)
    found += _bridge_check(bridges, max_gap_frames, figures)
    if need.any() and share < COVERAGE_DOUBTFUL:
        found.append((FAILED if share < COVERAGE_FAILED else DOUBTFUL,
                      f"the final track estimates {100 * share:.0f} % of the frames two views see"
                      + _coverage_range_clause(tri, chain_m_at_L1, height_margin, scale, figures)))
    if len(cams) >= 2 and need.any():
        figures["depth_sigma_mm"], _ = depth_precision(views)
        floor = np.maximum(tri_all, pixel_noise_px)
        fitted = _view_misses(cams, uv_px, final, fit_views, KEYPOINT_JOINTS)
        min_px = FIT_MIN_IMAGE_SHARE * max(max(cams[v].size_wh) for v in fit_views)
        kind, why, rs, fig = _ratio_check(frames, fitted, floor, what="the final track's joints",
                                          failed_ratio=FIT_FAILED_RATIO, min_px=min_px)
        figures["fit"] = {**fig, "views": [cams[v].name for v in fit_views]}
        found.append((kind, why))
        ranges += rs
        if held_out is not None:
            height = (chain_m_at_L1, height_margin)
            more, rs, figures["held_out"] = _held_out_check(frames, views, final, held_out, pixel_noise_px, height)
            found += more
            ranges += rs
        seen2 = two_view_share(uv_px)
        figures["inner_two_view_share"] = _r(seen2)
        if primary_mode and seen2 >= TWO_VIEW_SHARE:   # where one view sees the arms, nothing triangulates them
            found += _geometry_check(cams, final, max_vergence_deg, figures)
        if not primary_mode and seen2 < TWO_VIEW_SHARE:
            found.append((DOUBTFUL, f"two or more views see only {100 * seen2:.0f} % of the elbows and shoulders seen: "
                                    "all-views has little to triangulate them from (primary fits one view's rays)"))
    found = [f for f in found if f[0] != CONSISTENT]
    found.sort(key=lambda f: -_RANK[f[0]])
    return Verdict(found[0][0] if found else CONSISTENT, tuple(w for _, w in found), tuple(sorted(set(ranges))),
                   figures)


def _coverage_range_clause(tri: np.ndarray, chain_m_at_L1: float | None, margin: float, scale: tuple | None,
                           figures: dict) -> str:
    """Few frames estimated: "; <the height the views' triangulation points to>, outside the configured
    range" where that span lies wholly beyond it (the solver's window then has no root to offer; a
    172 cm person against 100-101 cm tracked nothing, and nothing said why), else ""."""
    if scale is None or chain_m_at_L1 is None:
        return ""
    h = triangulated_height_cm(tri, chain_m_at_L1)
    if h is None or not _beyond(h, margin, scale[2]):
        return ""
    figures["height_cm_triangulated"], figures["height_outside_range"] = h, True
    return "; " + range_miss(h, margin, scale[2])


def range_miss(h: float, margin: float, range_cm: tuple) -> str:
    """"the views' own triangulation ... point to a person of a-b cm (...), outside the configured
    lo-hi cm: widen ..." (the verdict, and ``pipeline.check_tracked`` when nothing was tracked)."""
    said = _points_to(h, margin, "the views'")
    widen = "" if h > MM_CALIBRATION_CM else ": widen skeleton.height_min_cm / skeleton.height_max_cm"
    return f"{said}, outside the configured {range_cm[0]:g}-{range_cm[1]:g} cm{widen}"


def _unchecked(share: float) -> tuple[str, str]:
    """No frame's keypoints are seen by two views: failed when the track estimates nothing (it was
    'consistent', every check having nothing to look at), else doubtful (nothing can check it)."""
    if share == 0.0:
        return FAILED, "the final track estimates no frame, and no frame's keypoints are seen by two views"
    return DOUBTFUL, (f"no frame's keypoints are seen by two views: nothing measured checks the final track "
                      f"({100 * share:.0f} % of the frames estimated)")


def _bridge_check(bridges, max_gap_frames: int | None, figures: dict) -> list[tuple[str, str]]:
    """Doubtful when the final track bridges more than ``max_gap_frames`` frames in a row."""
    long = [(int(a), int(b)) for a, b in bridges if max_gap_frames is not None and b - a + 1 > max_gap_frames]
    if not long:
        return []
    figures["long_bridges"] = [list(r) for r in long]
    where = ", ".join(f"{a}-{b} ({b - a + 1})" for a, b in long)
    return [(DOUBTFUL, f"the final track bridges frames {where} with no measurement of their own (more than "
                       f"tracking.max_gap_frames = {max_gap_frames} in a row)")]


def _held_out_check(frames, views: Triangulated, final, held_out: int, pixel_noise_px: float, height: tuple):
    """Primary mode's stereo view, whose elbows and shoulders the estimate does not use: a gross miss
    (``HELD_OUT_FAILED_RATIO``) fails the run; depths ``HELD_OUT_Q_DOUBTFUL`` of the triangulation's
    own sigmas from the final track's (median) make it doubtful, with the height the views' own
    triangulation points to (``height``: the run's keypoint chain at L = 1, metres, or None: not said;
    the keypoints' margin); frames beyond ``HELD_OUT_Q_FRAME`` are listed. ``views``: :func:`triangulated`
    along the primary view. Returns (findings, ranges, figures)."""
    cams, uv_px, tri = views.cams, views.uv, views.tri
    name = cams[held_out].name
    miss = _view_misses(cams, uv_px, final, [held_out], INNER)
    tri_miss = triangulation_misses_px(views, INNER)
    ok = np.isfinite(miss) & np.isfinite(tri_miss)
    fig, q_t = depth_bias(views, final)
    fig = {**fig, "view": name, "median_px": _r(np.median(miss[ok])) if ok.any() else None,
           "floor_px": _r(np.median(np.maximum(tri_miss[ok], pixel_noise_px))) if ok.any() else None}
    found = []
    if ok.any() and fig["median_px"] > HELD_OUT_FAILED_RATIO * fig["floor_px"]:
        found.append((FAILED, f"in the held-out view {name}, the elbows and shoulders miss their keypoints by "
                              f"{fig['median_px']:.0f} px median, {fig['median_px'] / fig['floor_px']:.0f} x the "
                              "views' own triangulation"))
    if fig["q"] is not None and fig["q"] > HELD_OUT_Q_DOUBTFUL:
        found.append((DOUBTFUL, f"the held-out view {name} puts the elbows and shoulders {fig['q']:.1f} sigma from "
                                f"the final track's depth (median; about 1 where they agree)"
                                + _height_clause(tri, *height, fig)))
    return found, _ranges(frames, np.nan_to_num(q_t) > HELD_OUT_Q_FRAME, DOUBTFUL), fig


def _height_clause(tri: np.ndarray, chain_m_at_L1: float | None, margin: float, fig: dict,
                   whose: str = "their") -> str:
    """"; <whose> own triangulation's arms and shoulders point to a person of a-b cm (...)", or ""."""
    if chain_m_at_L1 is None:
        return ""
    fig["height_cm_triangulated"] = h = triangulated_height_cm(tri, chain_m_at_L1)
    if h is None:
        return ""
    # the clause claims nothing about the range: the margin is one take's detector's, and a narrow rig's
    # triangulated bones carry its depth noise; "outside" is said only where L is held at its window's end
    # too (the edge clause, :func:`_near_edge`)
    return "; " + _points_to(h, margin, whose)


def _points_to(h: float, margin: float, whose: str) -> str:
    """"<whose> own triangulation's arms and shoulders point to a person of a-b cm (...)"; beyond
    ``MM_CALIBRATION_CM`` it names the likely cause."""
    units = "; the calibration's translations in millimetres? they must be metres" if h > MM_CALIBRATION_CM else ""
    return (f"{whose} own triangulation's arms and shoulders point to a person of {h:.0f}-{h * (1.0 + margin):.0f} "
            f"cm (L x 180 cm, or up to {100 * margin:.0f} % more{units})")


def _beyond(h: float, margin: float, range_cm: tuple, top: bool | None = None) -> bool:
    """Whether the height span ``h`` to ``h (1 + margin)`` cm lies wholly above (``top``), below
    (``top`` False) or, with None, on either side of the configured ``range_cm``."""
    above, below = h > range_cm[1], h * (1.0 + margin) < range_cm[0]
    return (above or below) if top is None else (above if top else below)


def _near_edge(tri: np.ndarray, chain_m_at_L1: float, margin: float, scale: tuple, figures: dict) -> list:
    """Doubtful when L lies within ``L_NEAR_EDGE_REL`` of an end of its window and the views' own
    triangulation (:func:`triangulated_height_cm`) points to heights wholly beyond the range there."""
    L, (lo, hi), (lo_cm, hi_cm) = scale
    top, foot = L >= hi / (1.0 + L_NEAR_EDGE_REL), L <= lo * (1.0 + L_NEAR_EDGE_REL)
    h = triangulated_height_cm(tri, chain_m_at_L1) if np.isfinite(L) and (top or foot) else None
    if h is None or not _beyond(h, margin, (lo_cm, hi_cm), top):
        return []
    figures["height_cm_triangulated"] = h
    said = _points_to(h, margin, "the views'")
    return [(DOUBTFUL, f"L {L:.3f} is near the {'top' if top else 'foot'} of the window the configured "
                       f"{lo_cm:g}-{hi_cm:g} cm allow, and {said}, outside it: scale and "
                       "bones doubtful; widen skeleton.height_min_cm / skeleton.height_max_cm")]


def triangulated_height_cm(tri: np.ndarray, chain_m_at_L1: float) -> float | None:
    """The height (``L x 180 cm``) the views' own triangulation (``tri``, ``Triangulated.tri``)
    of the keypoints points to: the median over the frames of its chain (two forearms, two upper arms
    and the shoulder width: ``choose.proportions.bone_lengths``, metres) over the run's chain at L = 1
    (``chain_m_at_L1``); None with fewer than 10 frames. On a narrow rig the triangulated bones carry
    the depth noise."""
    chain = sum(b.sum(axis=1) for b in bone_lengths(tri).values())
    chain = chain[np.isfinite(chain)]
    if chain.size < 10 or not chain_m_at_L1 > 0:
        return None
    return _r(180.0 * float(np.median(chain)) / float(chain_m_at_L1))


def _views_agree(cams: Sequence[Camera], tri_miss: np.ndarray, figures: dict) -> list[tuple[str, str]]:
    """Failed when the views' own triangulation misses the keypoints (``tri_miss``: per frame, px) by
    more than ``FIT_MIN_IMAGE_SHARE`` of the longest image side, median over the frames."""
    longest = max(max(c.size_wh) for c in cams)
    miss = float(np.median(tri_miss))
    figures["triangulation_px"] = _r(miss)
    if miss <= FIT_MIN_IMAGE_SHARE * longest:
        return []
    return [(FAILED, f"the views' keypoints do not meet in 3D: their own triangulation misses them by {miss:.0f} px "
                     f"median, {100 * miss / longest:.0f} % of the image (a detector's errors stay under 2.5 %): check "
                     "the calibration, the views' names and that the videos are synchronised")]


#: all-views needs two views on at least this share of the elbows and shoulders: the verdict's check, primary's
#: advice to run all-views, and ``measurements.joints = "auto"``'s choice (``run.recording.auto_joints``)
TWO_VIEW_SHARE = 0.5


def two_view_share(uv_px: np.ndarray) -> float:
    """The share of the elbows and shoulders seen (frame by frame, joint by joint; ``uv_px`` (T, V, 7, 2)
    raw pixels, NaN unseen) that two or more views see (0 when none is seen)."""
    seen = np.isfinite(np.asarray(uv_px, dtype=np.float64)[:, :, list(INNER)]).all(axis=-1).sum(axis=1)   # (T, 4)
    return float((seen >= 2).sum() / max(int((seen >= 1).sum()), 1))


def _geometry_check(cams, final, max_vergence_deg: float, figures: dict) -> list[tuple[str, str]]:
    """Primary mode on views that see the person more than ``max_vergence_deg`` apart: doubtful."""
    angle, i, j = widest_pair_at_track(cams, final)
    figures["vergence_deg"] = None if not np.isfinite(angle) else _r(angle)
    if np.isfinite(angle) and angle >= max_vergence_deg:
        return [(DOUBTFUL, f"primary mode on views {angle:.0f} deg apart at the person ({cams[i].name} and "
                           f"{cams[j].name}): their own triangulation is better conditioned than one view's rays, "
                           "run all-views")]
    return []


def depth_bias(views: Triangulated, track: np.ndarray) -> tuple[dict, np.ndarray]:
    """How the track's depths (``track`` (T, 7, 3) world metres) along the view ``views.view`` sit against
    the views' own triangulation of the same keypoints (elbows and shoulders), in the triangulation's
    own depth 1-sigma.

    d = depth(track) - depth(tri), metres, per frame and joint with both; sigma_z: the
    triangulation's depth 1-sigma along that view at a pixel noise of sqrt(2) x the median
    triangulation residual of those points (the views' independent noise; at least half a pixel).
    Returns ``bias_m`` (median d), ``spread_m`` (1.4826 x its median absolute deviation),
    ``q`` (median |d| / sigma_z), ``q90`` (its 90th percentile), ``noise_px`` and ``n``; and (T,)
    per frame the median of |d| / sigma_z over its joints (NaN: none).
    """
    J = list(INNER)
    none = {"bias_m": None, "spread_m": None, "q": None, "q90": None, "noise_px": None, "n": 0}
    q_t = np.full(views.uv.shape[0], np.nan)
    P = np.asarray(track, dtype=np.float64)[:, J]
    ok, noise = _inner_noise(views, np.isfinite(P).all(axis=-1))
    if noise is None:
        return {**none, "n": int(ok.sum())}, q_t
    cam = views.cams[views.view]
    d = cam.depth(P[ok]) - cam.depth(views.tri[:, J][ok])
    q = np.abs(d) / (noise * views.per_px[ok])
    qa = np.full(ok.shape, np.nan)
    qa[ok] = q
    seen = np.isfinite(qa).any(axis=1)
    q_t[seen] = np.nanmedian(qa[seen], axis=1)
    bias = float(np.median(d))
    return ({"bias_m": _r(bias), "spread_m": _r(1.4826 * np.median(np.abs(d - bias))), "q": _r(np.nanmedian(q)),
             "q90": _r(np.nanpercentile(q, 90)), "noise_px": _r(noise), "n": int(ok.sum())}, q_t)


def held_out_depths(views: Triangulated) -> tuple[np.ndarray, np.ndarray]:
    """(T, 4) the views' own triangulation's depth of the elbows and shoulders along the view ``views.view``
    and (T, 4) its 1-sigma, metres, as :func:`depth_bias` measures them (the noise the residuals of all
    of them show times ``views.per_px``); NaN where no triangulation, and everywhere under 10 points."""
    J = list(INNER)
    z = np.full(views.per_px.shape, np.nan)
    ok, noise = _inner_noise(views)
    if noise is None:
        return z, z.copy()
    z[ok] = views.cams[views.view].depth(views.tri[:, J][ok])
    return z, noise * views.per_px


def depth_precision(views: Triangulated) -> tuple[float | None, float | None]:
    """How well the views fix the elbows' and shoulders' depth: the median 1-sigma, mm, of their own
    triangulation at the pixel noise its residuals show (``views.per_px`` times it), and that noise (px);
    (None, None) under 10 points."""
    ok, noise = _inner_noise(views)
    if noise is None:
        return None, None
    return _r(1000.0 * float(np.nanmedian(noise * views.per_px[ok]))), _r(noise)


def _inner_noise(views: Triangulated, also: np.ndarray | None = None) -> tuple[np.ndarray, float | None]:
    """(T, 4) the elbows and shoulders triangulated (and ``also`` (T, 4), where given), and the views'
    pixel noise on those points (:func:`_noise_px`; None under 10 points)."""
    J = list(INNER)
    ok = np.isfinite(views.tri[:, J]).all(axis=-1)
    if also is not None:
        ok &= also
    if ok.sum() < 10:
        return ok, None
    uv = views.uv[:, :, J].transpose(0, 2, 1, 3)[ok]                          # (n, V, 2)
    return ok, _noise_px(list(views.cams), views.tri[:, J][ok], uv)


def depth_sigma_per_px(cameras: Sequence[Camera], uv_px: np.ndarray, tri: np.ndarray, axis: np.ndarray,
                       joints: Sequence[int] = INNER) -> np.ndarray:
    """(T, J) the depth 1-sigma (m) along the unit ``axis`` (3,) of the triangulation ``tri`` (T, 7, 3)
    of ``joints`` at one pixel of noise in each view that sees them (``uv_px`` (T, V, 7, 2)); NaN where
    ``tri`` has no point or its information is singular (:func:`_depth_sigma_per_px`)."""
    J = list(joints)
    X = np.asarray(tri)[:, J]
    ok = np.isfinite(X).all(axis=-1)
    out = np.full(ok.shape, np.nan)
    if ok.any():
        uv = np.asarray(uv_px, dtype=np.float64)[:, :, J].transpose(0, 2, 1, 3)[ok]   # (n, V, 2)
        out[ok] = _depth_sigma_per_px(list(cameras), X[ok], uv, axis)
    return out


def _noise_px(cams: list, X: np.ndarray, uv: np.ndarray) -> float:
    """The views' independent pixel noise at the points ``X`` (n, 3) seen at ``uv`` (n, V, 2) raw
    pixels: sqrt(2) x the median residual of their triangulation, at least half a pixel."""
    res = np.stack([np.linalg.norm(c.project(X) - uv[:, v], axis=-1) for v, c in enumerate(cams)], axis=1)
    return max(float(np.sqrt(2.0) * np.nanmedian(res)), 0.5)


def _depth_sigma_per_px(cameras: Sequence[Camera], X: np.ndarray, uv: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(n,) the 1-sigma along the unit ``axis`` (3,) of the triangulation of the n points ``X`` (n, 3)
    world metres at one pixel of noise per coordinate in each view that sees them (``uv`` (n, V, 2),
    NaN unseen): sqrt(a^T (sum_v J_v^T J_v)^-1 a), J_v the projection's 2 x 3 Jacobian (central
    differences of 1 mm). NaN where the information is singular."""
    h = 1e-3
    info = np.zeros((len(X), 3, 3))
    for v, cam in enumerate(cameras):
        seen = np.isfinite(uv[:, v]).all(axis=-1)
        Jv = np.stack([(cam.project(X + h * e) - cam.project(X - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
        Jv[~seen] = 0.0
        info += np.einsum("nki,nkj->nij", Jv, Jv)
    a = np.asarray(axis, dtype=np.float64)
    out = np.full(len(X), np.nan)
    good = np.linalg.cond(info) < 1e12
    out[good] = np.sqrt(np.einsum("i,nij,j->n", a, np.linalg.inv(info[good]), a))
    return out


def _view_misses(cameras: Sequence[Camera], uv_px: np.ndarray, track: np.ndarray, views: Sequence[int],
                 joints: Sequence[int]) -> np.ndarray:
    """(T,) per frame the median pixel distance between the keypoints of ``joints`` in ``views`` and
    the reprojection of ``track`` (T, 7, 3) (NaN: none seen)."""
    uv = np.asarray(uv_px, dtype=np.float64)
    V, J = list(views), list(joints)
    d = np.linalg.norm(reproject([cameras[v] for v in V], track)[:, :, J] - uv[:, V][:, :, J], axis=-1)
    return _masked_median(d, np.isfinite(d))
