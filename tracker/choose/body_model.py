"""The body model of one recording: this person's bone proportions and body scale L, decided once.

:class:`BodyModel` is the one typed decision of the offline pass (``run.offline``; the online
warm-up, ``choose.warmup``, shares its scale choice): proportions, L (height / 180 cm,
dimensionless), its 1-sigma in log, and what was measured. The proportion calibration
(:func:`calibrate_proportions`, ``choose.proportions``) proposes ratios. Primary mode decides with
:func:`primary_body`: the defaults, the calibrated and the measured proportions compete at their L
modes by their Viterbi path cost with the N-from-eyes depth cost (:func:`choose_scale`), the
shoulder width used where its L closes this person's chains (:func:`scale_with_width`); all-views
with :func:`all_views_body`. The solver's L window is then narrowed around the decided L by one
rule, :func:`narrowed`. The candidate noise is raised to what the wrist depths carry
(:func:`noise_matched_params`). World metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np

from tracker.choose.candidates import CandidateParams
from tracker.choose.kalman import TrackingParams
from tracker.choose.proportion_prior import ProportionPrior, log_ratios_of
from tracker.choose.scale_prior import ScalePrior
from tracker.choose.viterbi import OfflinePath, estimate_L_modes, smallest_supported_L
from tracker.errors import TrackerError
from tracker.geometry.skeleton import Joint, Proportions
from tracker.measure.measurement import Measurement
from tracker.measure.neck import (
    LEARNED_OFFSET_STD_M,
    NECK_OFFSET_STD_M,
    learn_neck_offset,
    neck_depth_costs,
    neck_depth_deviation,
)
from tracker.types import FrameCandidates

if TYPE_CHECKING:
    from tracker.choose.proportions import ProportionsReport

log = logging.getLogger(__name__)

#: primary mode with a measured shoulder width: the L modes scored lie within this relative distance
#: of the width's L (the detector's shoulder keypoints sit a few cm off the reference's: 28-35 cm
#: against 33.3 on the shared recording's 12 pairs)
WIDTH_L_GATE = 0.10


class ScaleChoice(NamedTuple):
    """:func:`choose_scale`'s pick: proportions (cm at L = 1), L (dimensionless), its path cost,
    the hypothesis's candidates over the whole L range, index (T,) the chosen candidate per
    frame into them, and offset_correction_m, the learned eye-to-N offset correction (metres;
    None: not learned)."""

    proportions: Proportions
    L: float
    cost: float
    candidates: list
    index: np.ndarray
    offset_correction_m: float | None


def _wrist_depth_stds(measurements: list[Measurement]) -> np.ndarray:
    """Every measured wrist's depth 1-sigma over the sequence, metres (finite, positive)."""
    return np.array([s for m in measurements for s in m.wrist_std_m if np.isfinite(s) and s > 0])


def closing_L_rel_std(measurements: list[Measurement], cparams: CandidateParams, floor: float = 0.01) -> float:
    """Relative 1-sigma of the L at which the true branch closes a frame's chain, from the wrist
    depth noise: each wrist's depth error (``wrist_std_m``) moves a chain end along its ray, which
    changes the closing L by about that error over the chain's length (``L * sum(m)``, with the
    middle of the height range). At least ``floor`` (the keypoints' own noise). Dimensionless."""
    sd = _wrist_depth_stds(measurements)
    if sd.size == 0:
        return floor
    chain = cparams.typical_L() * float(np.sum(cparams.proportions.chain_m()))
    return max(floor, float(np.median(sd)) * np.sqrt(2.0) / chain)


def noise_matched_params(tparams: TrackingParams, measurements: list[Measurement],
                         cparams: CandidateParams) -> TrackingParams:
    """``tparams`` with the candidate noise raised to what the wrist depths carry.

    A candidate's joints hang on the two wrists: a wrist depth error (``wrist_std_m``, large at a
    narrow baseline: about 4 cm at 12 cm and 2.5 m) moves the whole chain and its closing L. So
    the joint noise ``meas_std_m`` is at least the median wrist depth std (through ``chain_gain``)
    and ``L_std`` at least :func:`closing_L_rel_std` times the middle L. Unchanged on wide
    baselines, where the pixel noise dominates.
    """
    sd = _wrist_depth_stds(measurements)
    if sd.size == 0:
        return tparams
    w = float(np.median(sd))
    gain = max(tparams.chain_gain, w / max(tparams.meas_std_m / tparams.chain_gain, 1e-12))
    L_std = max(tparams.L_std, closing_L_rel_std(measurements, cparams) * cparams.typical_L())
    return replace(tparams, chain_gain=gain, L_std=L_std)


def calibrate_proportions(measurements: list[Measurement], cparams: CandidateParams, joints_mode: str,
                          prior: ProportionPrior | None = None, scale_prior: ScalePrior | None = None,
                          map_of=None) -> ProportionsReport | None:
    """This person's proportions from the sequence (``tracker.choose.proportions``), or None if too few frames.

    ``primary``: only the primary view's rays and the wrist depths inform it (the paper's premise);
    ``all-views``: bone lengths between joints triangulated from several views.
    prior : the keypoint skeleton's prior: the estimate is its MAP, and the report says whether the
    data identified it (``identified``, ``reason``; the prior's median is kept when not).
    scale_prior : all-views: L is the MAP of the measured chain total and this prior on L
    (``tracker.choose.scale_prior``; the report's ``L_data`` keeps the measured one).
    map_of : primary: ``map_of(fn)``, a context giving a (parallel) map of ``fn`` for the ratio search's
    solves (``proportions.estimate_proportions_from_chains``).
    """
    from tracker.choose import proportions as prop_mod
    from tracker.geometry import chain_solver

    try:
        if joints_mode == "all-views":
            pts = np.stack([m.fixed for m in measurements]).copy()
            pts[:, Joint.R_WRIST] = [m.wrists[0] for m in measurements]
            pts[:, Joint.L_WRIST] = [m.wrists[1] for m in measurements]
            both = np.all(np.isfinite(pts[:, [Joint.R_SHOULDER, Joint.L_SHOULDER]]), axis=(1, 2))
            pts[both, Joint.NECK] = 0.5 * (pts[both, Joint.R_SHOULDER] + pts[both, Joint.L_SHOULDER])
            return prop_mod.estimate_proportions_from_points(pts, reference=cparams.proportions, prior=prior,
                                                             scale_prior=scale_prior)
        inner = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]
        chain4 = [m for m in measurements if m.mode == "chain4"]
        inputs = [(m.wrists[0], m.wrists[1], m.ray_o[inner], m.ray_d[inner]) for m in chain4]
        return prop_mod.estimate_proportions_from_chains(chain_solver.solve_chain, inputs, cparams.proportions,
                                                         cparams.height, L_rel_std=closing_L_rel_std(chain4, cparams),
                                                         prior=prior, map_of=map_of)
    except TrackerError as exc:
        log.warning("proportions not calibrated: %s", exc)
        return None


def choose_scale(meas: list[Measurement], hypotheses: list, candidates_with, camera, tparams: TrackingParams,
                 *, n_modes: int = 4, min_neck_frames: float = 0.3, offset_std_m: float = NECK_OFFSET_STD_M,
                 learn_offset: bool = True, prior: ProportionPrior | None = None,
                 width_m: float | None = None, width_gate: float = WIDTH_L_GATE, more_unary=None,
                 map_fn=None) -> ScaleChoice | None:
    """Primary mode: the proportions and body scale L whose best path explains the sequence best.

    hypotheses : (Proportions, number of ratios fitted to this sequence) pairs, e.g. the defaults (0)
    and the calibrated ones (2); a fitted one pays the BIC penalty ``k ln(n)``, n the scalar
    measurements (2 per seen inner joint, 3 per wrist, 1 per N). candidates_with :
    ``candidates_with(proportions)`` -> per frame ``FrameCandidates`` over the whole L range. Each
    (proportions, L mode) pair, up to ``n_modes`` modes each, is scored by its Viterbi path cost
    (``viterbi.OfflinePath.choose``) with each candidate's N depth against the N measured from the
    eyes as an extra unary cost (``neck.neck_depth_costs``, offset 1-sigma ``offset_std_m``), plus
    ``more_unary(candidates)`` if given. learn_offset : each pair learns its own eye-to-N offset from
    its first path (:func:`learn_neck_offset`) and is scored again with its chain4 frames' N costs
    centred on it (1-sigma ``LEARNED_OFFSET_STD_M``). prior : a ``ProportionPrior`` whose cost each
    hypothesis also pays. width_m : the measured shoulder width (metres) or None: each hypothesis
    then scores only the L modes within ``width_gate`` (relative) of the width's L
    (``width_m / shoulder_width``), and that L. map_fn : ``map_fn(fn, hypotheses)``, perhaps parallel.

    Returns the cheapest as a :class:`ScaleChoice` (its learned offset correction included), or None
    when fewer than ``min_neck_frames`` of the frames have a measured N.
    """
    has_neck = np.mean([np.all(np.isfinite(m.neck)) for m in meas]) if meas else 0.0
    if has_neck < min_neck_frames:
        return None
    n_obs = sum(2 * int(np.sum(np.all(np.isfinite(m.ray_d[[1, 2, 3, 4]]), axis=1)))
                + 3 * int(np.sum(np.all(np.isfinite(m.wrists), axis=1))) + int(np.all(np.isfinite(m.neck)))
                for m in meas)
    def scored(hyp: tuple) -> tuple:
        """(wide candidates, [(L0, path cost, idx, offset correction) per scored L mode]) of one hypothesis."""
        props, k_fit = hyp
        out = []
        wide = candidates_with(props)
        dev = [neck_depth_deviation(c, m, camera) for c, m in zip(wide, meas)]
        nstd = [m.neck_std_m for m in meas]
        extra = neck_depth_costs(dev, nstd, offset_std_m)
        if more_unary is not None:
            extra = [a + b for a, b in zip(extra, more_unary(wide))]
        path = OfflinePath(wide, tparams)   # the modes' choices share the motion terms
        modes = estimate_L_modes(wide, tparams, n_modes)
        if width_m is not None:
            L_w = 100.0 * float(width_m) / props.shoulder_width_cm
            modes = np.r_[[L_w], [L0 for L0 in modes if abs(L0 / L_w - 1.0) <= width_gate]]
        for L0 in modes:
            idx, cost, corr = _mode_path(path, float(L0), extra, wide, dev, nstd, meas, camera, learn_offset)
            cost += k_fit * np.log(max(n_obs, 1))
            if prior is not None:
                cost += float(prior.cost(log_ratios_of(props)))
            log.debug("scale hypothesis %s L %.4f: offset correction %s m, path cost %.1f", props, L0, corr, cost)
            out.append((float(L0), float(cost), idx, corr))
        return wide, out

    best = None
    runs = map_fn(scored, hypotheses) if map_fn is not None else [scored(h) for h in hypotheses]
    for (props, _), (wide, modes_scored) in zip(hypotheses, runs):
        for L0, cost, idx, corr in modes_scored:
            if best is None or cost < best[2]:
                best = ScaleChoice(props, L0, cost, wide, idx, corr)
    return best


def _mode_path(path: OfflinePath, L0: float, extra: list, wide: list, dev: list, nstd: list, meas: list[Measurement],
               camera, learn_offset: bool) -> tuple[np.ndarray, float, float | None]:
    """One L mode's cheapest path of :func:`choose_scale`: (T,) index, its cost, and the eye-to-N
    offset correction (metres) it learned (None: ``learn_offset`` off). With ``learn_offset`` the
    path is chosen again with its chain4 frames' N costs centred on the learned offset (1-sigma
    ``LEARNED_OFFSET_STD_M``; N-built frames, the occluded modes, are not scored)."""
    idx, cost, _ = path.choose(L0, extra_unary=extra)
    if not learn_offset:
        return idx, cost, None   # the caller may learn it from the chosen path
    learned = learn_neck_offset(wide, idx, meas, camera)
    if learned is None:
        return idx, cost, 0.0
    corr = learned[0]
    dev_c = [d - corr if m.mode == "chain4" else np.full(len(d), np.nan) for d, m in zip(dev, meas)]
    idx, cost, _ = path.choose(L0, extra_unary=neck_depth_costs(dev_c, nstd, LEARNED_OFFSET_STD_M))
    return idx, cost, corr


#: the offline pass: the solver searches L within this relative window around the decided L
L_WINDOW = 0.06
#: the online tracker after a warm-up that used the shoulder width: its L window around that L, which
#: may reach beyond the solver's (benchmarks/README.md "Online tracker: the shoulder width in the warm-up")
ONLINE_L_WINDOW = 0.15
#: primary mode: the shoulder width fixes the scale choice's L only when the L window narrowed around
#: it gives candidates on at least this share of the frames the streaming pass has candidates on
WIDTH_MIN_REACH = 0.05

#: the scale note's words for where primary mode's proportions came from
_SOURCE_LABEL = {"defaults": "the configured ones (they explained the sequence better than the calibration's)",
                 "calibrated": "the calibration's", "measured-bones": "the bones measured between the fixed ends"}


@dataclass(frozen=True, eq=False)
class BodyModel:
    """One recording's body: proportions (cm at L = 1), L (None: not decided), and their evidence.

    L_log_std : 1-sigma of log L (all-views: from the triangulated bones' spread; None: not
    measured). notes : what the decision measured, for the summary's ``scale`` line.
    bone_rel_spread : all-views, the triangulated bones' relative spread (the sequence fit's bone
    term; None: not measured).
    """

    proportions: Proportions
    L: float | None
    L_log_std: float | None = None
    notes: tuple[str, ...] = ()
    bone_rel_spread: float | None = None


def narrowed(cparams: CandidateParams, props: Proportions, L: float, window: float | None = None, *,
             within_solver: bool = True) -> CandidateParams:
    """``cparams`` with ``props`` and the solver's L window ``window`` (relative; None: ``L_WINDOW``) around ``L``.

    The one narrowing rule, shared by the offline pass and the warm-up: the new window lies within
    ``cparams.solver_L_range()`` (an ``L`` outside it is first moved to its nearest end), unless
    ``within_solver=False`` (the online tracker's :data:`ONLINE_L_WINDOW`).
    """
    window = L_WINDOW if window is None else float(window)
    if not within_solver:
        return replace(cparams, proportions=props, L_range=(L / (1.0 + window), L * (1.0 + window)))
    lo0, hi0 = cparams.solver_L_range()
    L = min(max(float(L), lo0), hi0)
    return replace(cparams, proportions=props, L_range=(max(L / (1.0 + window), lo0), min(L * (1.0 + window), hi0)))


def reach(cands: list[FrameCandidates]) -> int:
    """The number of frames with at least one candidate."""
    return sum(1 for c in cands if len(c))


def scale_with_width(meas: list, hypotheses: list, arms: Proportions | None, cands_of, camera, tparams,
                     width_m: float | None, cparams: CandidateParams,
                     candidates_with: Callable[[CandidateParams, float], list[FrameCandidates]], stream_reach: int,
                     **choose_kw) -> tuple[ScaleChoice | None, tuple[CandidateParams, list[FrameCandidates]] | None]:
    """Primary mode's scale choice with the shoulder width where its L closes this person's chains.

    :func:`choose_scale` of ``hypotheses`` and the measured bones ``arms`` (if any) with the
    candidates ``cands_of(proportions)`` (``choose_kw`` goes to it); the L gate around the width's
    L is 0 when ``arms`` compete, else ``WIDTH_L_GATE``. The width is used when its L lies in the
    solver's window and the window :func:`narrowed` around it gives candidates
    (``candidates_with(cparams, L_prior)``) on at least ``WIDTH_MIN_REACH`` of ``stream_reach``
    frames, else the choice is made again without it. Returns (the choice or None, the narrowed
    parameters and candidates where the width was used, else None).
    """
    hyps = list(hypotheses) + ([(arms, 0)] if arms is not None else [])
    gate = 0.0 if arms is not None else WIDTH_L_GATE
    for w in ((width_m, None) if width_m is not None else (None,)):
        pick = choose_scale(meas, hyps, cands_of, camera, tparams, width_m=w, width_gate=gate, **choose_kw)
        if w is None or pick is None:
            return pick, None
        lo0, hi0 = cparams.solver_L_range()
        if not lo0 <= pick.L <= hi0:   # outside the height range's window: not this person's scale there
            log.info("primary-mode scale: the shoulder width's L %.4f is outside the window L %.3f-%.3f; not used",
                     pick.L, lo0, hi0)
            continue
        cp_w = narrowed(cparams, pick.proportions, pick.L)
        cands_w = candidates_with(cp_w, pick.L)
        if reach(cands_w) >= WIDTH_MIN_REACH * stream_reach:
            return pick, (cp_w, cands_w)
        log.info("primary-mode scale: the shoulder width's L %.4f closes %d of %d frames; not used",
                 pick.L, reach(cands_w), stream_reach)
    return None, None   # not reached: the last pass has no width


def primary_body(meas: list, defaults: Proportions, report: ProportionsReport | None, arms: Proportions | None,
                 width_m: float | None, cparams: CandidateParams, camera, tparams,
                 candidates_with: Callable[[CandidateParams, float], list[FrameCandidates]], L_stream: float,
                 stream_reach: int, notes: tuple[str, ...] = (), **choose_kw
                 ) -> tuple[BodyModel, tuple[CandidateParams, list[FrameCandidates]] | None]:
    """Primary mode's body model of a whole recording, and the width's narrowed candidates (or None).

    The hypotheses are the defaults, the calibrated proportions of ``report``
    (:func:`calibrate_proportions`; a fit that kept the prior's median pays no BIC penalty) and
    the measured bones ``arms``, each at its L modes (:func:`scale_with_width`; ``choose_kw`` goes
    to :func:`choose_scale`). Without N from the eyes the calibrated proportions take the smallest
    well-supported L mode of their candidates over the whole window (L None when none has an L).
    """
    k_fit = 2 if report is not None and report.identified else 0
    hyps = [(defaults, 0)] + ([(report.proportions, k_fit)] if report is not None else [])
    pick, with_width = scale_with_width(meas, hyps, arms,
                                        lambda pr: candidates_with(replace(cparams, proportions=pr), L_stream),
                                        camera, tparams, width_m, cparams, candidates_with, stream_reach, **choose_kw)
    notes = list(notes)
    if pick is not None:
        props, L = pick.proportions, float(pick.L)
        log.info("primary-mode scale: %s, L %.4f", props, L)
        if arms is not None:
            notes.append("the measured bones " + ("chosen" if props == arms else "not chosen"))
        if with_width is None and width_m is not None:   # its own clause: it is about the width, not the bones
            notes.append("the shoulder width not used (its L lies outside the window or closes too few frames)")
        source = ("measured-bones" if arms is not None and props == arms else
                  "calibrated" if report is not None and props == report.proportions else "defaults")
        notes.append("proportions used: " + _SOURCE_LABEL[source])
        return BodyModel(props, L, notes=tuple(notes)), with_width
    if report is None:
        return BodyModel(defaults, None, notes=tuple(notes)), None
    props = report.proportions
    L0 = smallest_supported_L(candidates_with(replace(cparams, proportions=props), L_stream), tparams)
    L = float(L0) if np.isfinite(L0) else None
    log.info("primary-mode scale: no N from the eyes; smallest supported L mode %s", L)
    return BodyModel(props, L, notes=tuple(notes)), None


def all_views_body(report: ProportionsReport, prior: ScalePrior | None = None) -> BodyModel:
    """All-views' body model from the proportions calibrated on the triangulated joints: the
    candidates keep those joints' own scale (``L_data``, where their chains close), with its
    log 1-sigma and the bones' spread for the scale prior and the sequence fit. A note says so
    when the scale ``prior`` weighs more than the data (:func:`prior_scale_note`)."""
    L_data = float(report.L if report.L_data is None else report.L_data)
    note = prior_scale_note(L_data, report.L_data_log_std, prior)
    return BodyModel(report.proportions, L_data if np.isfinite(L_data) else None, L_log_std=report.L_data_log_std,
                     bone_rel_spread=report.bone_rel_spread, notes=(note,) if note else ())


def prior_scale_note(L_data: float, L_log_std: float | None, prior: ScalePrior | None) -> str:
    """"" or, when the triangulated bones' scale ``L_data`` (log 1-sigma ``L_log_std``) is weaker
    evidence than the scale ``prior`` (a narrow rig's depth noise), a clause saying that the body
    scale, and the height the summary prints, are mostly the prior's (an adult's), not measured."""
    if prior is None or L_log_std is None or not (np.isfinite(L_data) and L_log_std > prior.log_std):
        return ""
    return (f"the body scale is mostly the prior's (an adult's), not measured: the triangulated bones give "
            f"L = {L_data:.2f} +-{100 * L_log_std:.0f} % (their depth noise) against the prior's "
            f"{prior.median_L:.2f} +-{100 * prior.log_std:.0f} %")
