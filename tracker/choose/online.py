"""The online tracker: frame-by-frame choice among chain-solver branches with a Kalman filter.

Predict, score, gate, choose, update, coast, re-initialise, with a small bank of hypotheses
at start-up (life cycle in :class:`OnlineTracker`). The state layout, noise models, costs and
gate are those of :mod:`tracker.choose.kalman`; one :class:`~tracker.types.Choice` per frame,
joints (7, 3) in world metres.
Pure: numpy + filterpy, no IO, no rerun, no cv2.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from filterpy.kalman import KalmanFilter

from tracker.choose.kalman import (
    N_J,
    N_P,
    N_Z,
    TrackingParams,
    _cand_z,
    kf_update,
    make_filter,
    nan_to_zero,
    score_candidates,
    unary_costs,
)
from tracker.types import Choice, FrameCandidates

log = logging.getLogger(__name__)
#: row and column of each entry of the 7 joints' (3, 3) blocks in the (22, 22) measurement noise
_BLOCK_ROWS = np.repeat(np.arange(N_P), 3)
_BLOCK_COLS = (3 * (np.arange(N_P) // 3)[:, None] + np.arange(3)).reshape(-1)


# ============================================================================ online tracker
@dataclass(eq=False)
class _Hypothesis:
    kf: KalmanFilter
    cost: float
    coast: int = 0
    n_frames: int = 1
    last_index: int = -1
    last_joints: np.ndarray = field(default_factory=lambda: np.full((N_J, 3), np.nan))
    last_d2: float = np.nan


def _dedupe(z: np.ndarray, order: np.ndarray, tol_m: float, limit: int) -> list[int]:
    """Indices (taken in ``order``) of candidates that differ from every kept one by more than
    tol_m on some joint (or in which joints they estimate); at most ``limit``."""
    keep: list[int] = []
    for k in order:
        pk = z[k, :N_P].reshape(N_J, 3)
        dup = False
        for j in keep:
            pj = z[j, :N_P].reshape(N_J, 3)
            if not np.array_equal(np.isnan(pk[:, 0]), np.isnan(pj[:, 0])):
                continue
            diff = np.linalg.norm(pk - pj, axis=1)
            if np.all(np.isnan(diff)) or np.nanmax(diff) < tol_m:
                dup = True
                break
        if not dup:
            keep.append(int(k))
        if len(keep) >= limit:
            break
    return keep


class OnlineTracker:
    """Frame-by-frame choice among candidates with a Kalman filter (see the module docstring).

    Life cycle: the first frame with candidates starts a bank of hypotheses (one filter per
    distinct candidate, up to ``max_hypotheses``); each hypothesis follows its own best gated
    candidate and accumulates cost (negative log-likelihood); hypotheses that converge are
    merged; after at least ``startup_frames`` frames, once the lowest cumulative cost leads the
    next distinct hypothesis by ``lock_margin`` (or after ``startup_max_frames``), it wins and
    the tracker locks. Locked, each ``step`` predicts, scores every candidate, gates,
    updates on the cheapest gated one, or coasts on the prediction (flag ``"coast"``). After
    more than ``max_gap_frames`` coasting frames the track is dropped (flag ``"lost"``, joints
    NaN) and the next frame with candidates re-initialises a bank (flag ``"reinit"``); the
    body scale L carries over as a prior (one person).
    """

    def __init__(self, params: TrackingParams):
        self.params = params
        self._bank: list[_Hypothesis] | None = None
        self._kf: KalmanFilter | None = None
        self._coast = 0
        self._had_track = False
        self._L_prior: tuple[float, float] | None = None
        self._extra: np.ndarray | None = None

    # ------------------------------------------------------------------ state
    @property
    def locked(self) -> bool:
        """True once the start-up bank has decided."""
        return self._kf is not None

    # ------------------------------------------------------------------ steps
    def _start_bank(self, cands: FrameCandidates) -> Choice:
        p = self.params
        z = _cand_z(cands)
        u = unary_costs(cands, p)
        if self._extra is not None:
            u = u + nan_to_zero(self._extra)
        order = np.argsort(u, kind="stable")
        keep = _dedupe(z, order, tol_m=0.5 * p.meas_std_m, limit=p.max_hypotheses)
        self._bank = []
        for k in keep:
            L0, L0_var = float(z[k, -1]), None
            if self._L_prior is not None:
                # fuse the previous track's L (same person) with this candidate's
                Lp, vp = self._L_prior
                vc = p.L_std ** 2
                if np.isfinite(L0):
                    L0, L0_var = (Lp * vc + L0 * vp) / (vp + vc), vp * vc / (vp + vc)
                else:
                    L0, L0_var = Lp, vp
                L0_var = max(L0_var, 1e-8)
            kf = make_filter(p, z[k, :N_P].reshape(N_J, 3), L0, L0_var)
            cost0 = float(u[k])
            if self._L_prior is not None and np.isfinite(z[k, -1]):
                cost0 += (z[k, -1] - self._L_prior[0]) ** 2 / (self._L_prior[1] + p.L_std ** 2)
            self._bank.append(_Hypothesis(kf, cost0, last_index=int(k),
                                          last_joints=np.asarray(cands.joints[k], float).copy()))
        flags = ("reinit",) if self._had_track else ()
        self._had_track = True
        return self._bank_choice(flags + ("startup",))

    def _bank_choice(self, flags: tuple[str, ...]) -> Choice:
        best = min(self._bank, key=lambda h: h.cost)
        L = float(best.kf.x.reshape(-1)[-1])
        if best.coast:
            joints = best.kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy()
            return Choice(-1, joints, L, np.nan, flags + ("coast",))
        return Choice(best.last_index, best.last_joints.copy(), L, best.last_d2, flags)

    def _select(self, kf: KalmanFilter, cands: FrameCandidates) -> tuple[int, float, float]:
        """Predict has been done. Returns (index or -1, d2, cost) of the cheapest gated candidate."""
        if len(cands) == 0:
            return -1, np.nan, np.inf
        cost, d2, dof = score_candidates(kf, cands, self.params)
        if self._extra is not None:
            cost = cost + nan_to_zero(self._extra)
        inside = (dof > 0) & (d2 <= self.params.gate(dof))
        if not inside.any():
            return -1, np.nan, np.inf
        cost = np.where(inside, cost, np.inf)
        k = int(np.argmin(cost))
        return k, float(d2[k]), float(cost[k])

    @staticmethod
    def _update(kf: KalmanFilter, cands: FrameCandidates, k: int, update=None) -> np.ndarray:
        """Predict has been done: update on candidate k and return the frame's joints (7, 3) world
        metres: the candidate's, or with ``update`` (see :meth:`step`) the update with its joints'
        ``update.noise`` (7, 3, 3) m^2 and ``update.constrain`` of the posterior (NaN where the
        candidate is NaN)."""
        joints = np.asarray(cands.joints[k], float)
        if update is None:
            z = _cand_z(cands)[k]
            rows = np.flatnonzero(np.isfinite(z))
            kf_update(kf, z[rows], rows)
            return joints.copy()
        cov = np.asarray(update.noise(joints), float)
        z = np.r_[joints.reshape(N_P), float(cands.L[k])]   # _cand_z(cands)[k]
        R = np.zeros((N_Z, N_Z))
        R[_BLOCK_ROWS, _BLOCK_COLS] = cov.reshape(-1)   # the joints' (3, 3) blocks on the diagonal
        R[-1, -1] = kf.R[-1, -1]
        rows = np.flatnonzero(np.isfinite(z))
        kf_update(kf, z[rows], rows, R)
        post = kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy()
        post[~np.isfinite(joints).all(axis=1)] = np.nan
        return np.asarray(update.constrain(post, kf.P[:N_P, :N_P]), float)

    def start_from(self, seq: Sequence[FrameCandidates], index: Sequence[int], L_ref: float | None = None,
                   L_var: float | None = None, updates: Sequence | None = None) -> list[Choice]:
        """Lock on a track chosen over a warm-up (e.g. by :func:`choose_offline` on the first frames).

        Runs the filter through the chosen candidates ``seq[t].joints[index[t]]`` (index -1: a
        predict-only frame) and leaves the tracker locked on it, as if it had chosen them itself.
        L_ref / L_var : the warm-up's body scale and its variance (default: the first chosen
        candidate's L with variance ``L_std^2``). updates : optional per-frame ``update`` of
        :meth:`step` (from the second chosen frame on). Returns one Choice per warm-up frame.
        """
        p = self.params
        out: list[Choice] = []
        kf = None
        for i, (cands, k) in enumerate(zip(seq, index)):
            k = int(k)
            if kf is None:
                if k < 0:
                    out.append(Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, ("no-candidate",)))
                    continue
                L0 = float(cands.L[k]) if L_ref is None or not np.isfinite(L_ref) else float(L_ref)
                kf = make_filter(p, np.asarray(cands.joints[k], float), L0, L_var)
                self._had_track = True
                out.append(Choice(k, np.asarray(cands.joints[k], float).copy(), L0, np.nan, ("warm-up",)))
                continue
            kf.predict()
            if k < 0:
                kf.update(None)
                out.append(Choice(-1, kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy(), float(kf.x.reshape(-1)[-1]),
                                  np.nan, ("warm-up", "coast")))
                continue
            joints = self._update(kf, cands, k, updates[i] if updates is not None else None)
            out.append(Choice(k, joints, float(kf.x.reshape(-1)[-1]), np.nan, ("warm-up",)))
        self._kf, self._bank, self._coast = kf, None, 0
        if kf is not None and L_var is not None:
            kf.P[-1, -1] = min(kf.P[-1, -1], L_var)
        return out

    def step(self, cands: FrameCandidates, extra_unary: np.ndarray | None = None, update=None) -> Choice:
        """Process one frame: predict, score, gate, choose, update (or coast and flag).

        extra_unary : optional (K,) costs added to each candidate's (e.g. :func:`neck_depth_costs`
        of this frame); NaN counts 0.
        update : optional object with ``noise(joints (7, 3)) -> (7, 3, 3)`` (each joint's
        covariance, m^2) and ``constrain(joints (7, 3), cov (21, 21)) -> (7, 3)`` (world metres),
        e.g. :meth:`tracker.choose.online_refine.OnlineUpdate.bound` to this frame: once locked,
        the chosen candidate updates the filter with those covariances (instead of the isotropic
        ``meas_std_m``) and the Choice carries the constrained posterior instead of the candidate.
        Coasting frames and the start-up bank are unchanged.
        """
        self._extra = None if extra_unary is None else np.asarray(extra_unary, dtype=np.float64)
        try:
            return self._step(cands, update)
        finally:
            self._extra = None

    def _step(self, cands: FrameCandidates, update=None) -> Choice:
        p = self.params
        if self._kf is None and not self._bank:
            if len(cands) == 0:
                return Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, ("no-candidate",))
            return self._start_bank(cands)

        if self._bank is not None:   # start-up: every hypothesis follows its own best candidate
            survivors = []
            for h in self._bank:
                h.kf.predict()
                k, d2, cost = self._select(h.kf, cands)
                if k < 0:
                    h.kf.update(None)
                    h.coast += 1
                    h.cost += p.coast_cost
                    h.last_index, h.last_d2 = -1, np.nan
                else:
                    h.last_joints = self._update(h.kf, cands, k)
                    h.coast = 0
                    h.cost += cost
                    h.last_index, h.last_d2 = k, d2
                h.n_frames += 1
                if h.coast <= p.max_gap_frames:
                    survivors.append(h)
            if not survivors:
                return self._drop(cands)
            self._bank = self._merge(survivors)
            best = self._bank[0]
            margin = self._bank[1].cost - best.cost if len(self._bank) > 1 else np.inf
            if best.n_frames >= p.startup_max_frames or (best.n_frames >= p.startup_frames
                                                          and margin >= p.lock_margin):
                log.debug("locked after %d frames on a hypothesis of cost %.1f (margin %.1f, bank of %d)",
                          best.n_frames, best.cost, margin, len(self._bank))
                choice = self._bank_choice(())
                self._kf, self._bank = best.kf, None
                self._coast = best.coast
                return choice
            flags = ("startup",) + (("no-candidate",) if len(cands) == 0 else ())
            return self._bank_choice(flags)

        kf = self._kf
        kf.predict()
        k, d2, _ = self._select(kf, cands)
        L = float(kf.x.reshape(-1)[-1])
        if k < 0:
            kf.update(None)
            self._coast += 1
            if self._coast > p.max_gap_frames:
                return self._drop(cands)
            flags = ("coast",) + (("no-candidate",) if len(cands) == 0 else ())
            return Choice(-1, kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy(), L, np.nan, flags)
        joints = self._update(kf, cands, k, update)
        self._coast = 0
        return Choice(k, joints, float(kf.x.reshape(-1)[-1]), d2, ())

    def _merge(self, bank: list[_Hypothesis]) -> list[_Hypothesis]:
        """Sort by cost; drop hypotheses whose joints and L are within the noise of a cheaper one."""
        bank = sorted(bank, key=lambda h: h.cost)
        tol = 2.0 * self.params.meas_std_m
        keep: list[_Hypothesis] = []
        for h in bank:
            xh = h.kf.x.reshape(-1)
            dup = False
            for g in keep:
                xg = g.kf.x.reshape(-1)
                d = np.linalg.norm((xh[:N_P] - xg[:N_P]).reshape(N_J, 3), axis=1)
                if d.max() < tol and abs(xh[-1] - xg[-1]) < 2.0 * self.params.L_std:
                    dup = True
                    break
            if not dup:
                keep.append(h)
        return keep

    def _drop(self, cands: FrameCandidates) -> Choice:
        # the locked filter, else the start-up bank's cheapest
        kf = self._kf if self._kf is not None else min(self._bank, key=lambda h: h.cost).kf if self._bank else None
        if kf is not None:
            x = kf.x.reshape(-1)
            self._L_prior = (float(x[-1]), float(kf.P[-1, -1]) + self.params.L_std ** 2)
        self._kf, self._bank, self._coast = None, None, 0
        log.info("track lost after %d coasting frames", self.params.max_gap_frames)
        flags = ("coast", "lost") + (("no-candidate",) if len(cands) == 0 else ())
        return Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, flags)


def track_online(seq: Sequence[FrameCandidates], params: TrackingParams) -> list[Choice]:
    """Run an :class:`OnlineTracker` over a sequence; one Choice per frame."""
    tr = OnlineTracker(params)
    return [tr.step(c) for c in seq]
