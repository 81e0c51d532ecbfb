"""The body model of one recording: this person's bone proportions and body scale L, decided once.

:class:`BodyModel` is the one typed decision of the offline pass (``run.offline``; the online
warm-up, ``choose.warmup``, shares its scale choice): proportions, L (height / 180 cm,
dimensionless), its 1-sigma in log, and what was measured.
Primary mode decides it with :func:`primary_body` (the defaults, the calibrated and the measured
proportions compete in :func:`tracker.choose.scale.choose_scale`, the shoulder width used where
its L closes this person's chains: :func:`scale_with_width`); all-views with :func:`all_views_body`
(the proportions calibrated on the triangulated joints). The solver's L window is then narrowed
around the decided L by one rule, :func:`narrowed`, never beyond the window it had.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable

import numpy as np

from tracker.choose.candidates import CandidateParams
from tracker.choose.scale import WIDTH_L_GATE, ScaleChoice, choose_scale
from tracker.choose.viterbi import smallest_supported_L
from tracker.geometry.skeleton import Proportions
from tracker.types import FrameCandidates

if TYPE_CHECKING:
    from tracker.choose.proportions import ProportionsReport
    from tracker.choose.scale_prior import ScalePrior

log = logging.getLogger(__name__)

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
    (``scale.calibrate_proportions``; a fit that kept the prior's median pays no BIC penalty) and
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
