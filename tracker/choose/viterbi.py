"""The offline global choice: second-order Viterbi over the candidates of a whole sequence, with margins.

One candidate per frame, chosen jointly over the sequence and its constant body scale L
(:func:`choose_offline`; objective in its docstring). Also the min-marginal costs, the per-frame
margins of the choice and its runner-up (the best path through a distinct pose, :func:`runner_ups`),
the chosen joints (T, 7, 3), world metres, and the body scales tried: the peaks of the candidates'
L density (:func:`estimate_L_modes`). The measurement noise and unary evidence come from
:mod:`tracker.choose.kalman`.
Pure: numpy + scipy, no IO, no rerun, no cv2.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tracker.choose.kalman import N_J, N_P, TrackingParams, _cand_z, unary_costs
from tracker.types import FrameCandidates

log = logging.getLogger(__name__)


# ============================================================================ body-scale modes
def estimate_L_modes(seq: Sequence[FrameCandidates], params: TrackingParams, n_modes: int = 4, *,
                     return_density: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Body scales most candidates of the sequence agree on, best first (empty if no L).

    The true branch closes the chain at the same L in every frame, wrong branches at an L that
    wanders with the pose: up to ``n_modes`` local maxima of the candidates' L density (a Gaussian
    kernel of bandwidth ``L_std``; plausible candidates weigh 1, others 0.2), highest first,
    dimensionless. With ``return_density`` also their densities (weighted candidate counts).
    """
    Ls, ws = [], []
    for c in seq:
        if len(c):
            Ls.append(np.asarray(c.L, dtype=np.float64))
            ws.append(np.where(np.asarray(c.plausible, bool), 1.0, 0.2))
    empty = (np.zeros(0), np.zeros(0)) if return_density else np.zeros(0)
    if not Ls:
        return empty
    L, w = np.concatenate(Ls), np.concatenate(ws)
    ok = np.isfinite(L)
    if not ok.any():
        return empty
    L, w = L[ok], w[ok]
    h = params.L_std
    grid = np.arange(L.min() - 3 * h, L.max() + 3 * h, h / 10.0)
    dens = np.zeros(grid.size)
    for i in range(0, L.size, 4096):   # chunks keep the (grid, n) kernel matrix small
        dens += np.exp(-0.5 * ((grid[:, None] - L[None, i:i + 4096]) / h) ** 2) @ w[i:i + 4096]
    d = np.r_[-np.inf, dens, -np.inf]
    peaks = np.flatnonzero((d[1:-1] >= d[:-2]) & (d[1:-1] > d[2:]))
    peaks = peaks[np.argsort(-dens[peaks], kind="stable")][:n_modes]
    if return_density:
        return grid[peaks], dens[peaks]
    return grid[peaks]


def smallest_supported_L(seq: Sequence[FrameCandidates], params: TrackingParams, *, support: float = 0.3,
                         n_modes: int = 6) -> float:
    """The smallest body scale among the L modes whose density is at least ``support`` times the
    highest one (NaN if no candidate has an L): longer bones admit extra closures of wrong
    branches, which cluster at larger L.
    """
    modes, dens = estimate_L_modes(seq, params, n_modes, return_density=True)
    if modes.size == 0:
        return float("nan")
    keep = modes[dens >= support * dens.max()]
    return float(keep.min())


# ============================================================================ offline Viterbi
def _first_order(xi: np.ndarray, xj: np.ndarray, gap_s: float, params: TrackingParams) -> np.ndarray:
    """(Ki, Kj) |x_j - x_i|^2 / (2 sigma_m^2 + (v_std gap)^2) summed over coordinates finite in both."""
    d = xj[None, :, :] - xi[:, None, :]
    var = 2.0 * params.meas_std_m ** 2 + (params.velocity_std_m_s * gap_s) ** 2
    return np.nansum(d * d, axis=2) / var


def _L_cost(Li: np.ndarray, Lj: np.ndarray, gap_s: float, params: TrackingParams) -> np.ndarray:
    var = 2.0 * params.L_std ** 2 + params.L_drift_std ** 2 * gap_s
    d = Lj[None, :] - Li[:, None]
    return np.where(np.isfinite(d), d * d / var, 0.0)


def _triples(xh: np.ndarray, xi: np.ndarray, xj: np.ndarray, coef: tuple[float, float, float], w: float,
              cap: float) -> np.ndarray:
    """(Kh, Ki, Kj) capped second-order cost ``min(w |c_h x_h + c_i x_i + c_j x_j|^2, cap)`` of
    every triple (NaN coordinates count 0), computed in chunks of h to bound the memory."""
    c_h, c_i, c_j = coef
    Kh, Ki, Kj = xh.shape[0], xi.shape[0], xj.shape[0]
    out = np.empty((Kh, Ki, Kj))
    step = max(1, int(2_000_000 // max(1, Ki * Kj * N_P)))
    ij = c_i * xi[:, None, :] + c_j * xj[None, :, :]                      # (Ki, Kj, 21)
    for h0 in range(0, Kh, step):
        a = c_h * xh[h0:h0 + step, None, None, :] + ij[None]               # (kh, Ki, Kj, 21)
        out[h0:h0 + step] = np.minimum(np.nansum(a * a, axis=3) * w, cap)
    return out


def _step_plan(nz: list[int], p: TrackingParams) -> list[tuple[int, float, bool, tuple | None, float]]:
    """Per step n = 1 .. len(nz) - 1 of the offline path cost (see :func:`choose_offline`):
    ``(n, gap_s, first_order, coef, w)``. A step after a break, or the first of the sequence,
    pays the first-order cost and has no triple (``coef`` None); a break (a gap longer than
    ``max_gap_frames``) has neither (``first_order`` False, ``coef`` None); every other step
    pays the second-order cost of its triple with finite-difference coefficients ``coef`` and
    weight ``w`` (process plus measurement noise of the acceleration)."""
    dt = p.dt_s
    sig_a2 = p.accel_std_m_s2 ** 2
    sm2 = p.meas_std_m ** 2
    plan = []
    prev_break = True
    for n in range(1, len(nz)):
        gap_frames = nz[n] - nz[n - 1]
        gap_s = gap_frames * dt
        brk = gap_frames - 1 > p.max_gap_frames
        coef, w = None, 0.0
        if not brk and not prev_break:
            dt1, dt2 = (nz[n - 1] - nz[n - 2]) * dt, gap_s
            coef = (2.0 / (dt1 * (dt1 + dt2)), -2.0 / (dt1 * dt2), 2.0 / (dt2 * (dt1 + dt2)))
            w = 1.0 / (sig_a2 + sm2 * sum(c * c for c in coef))
        plan.append((n, gap_s, (not brk) and prev_break, coef, w))
        prev_break = brk
    return plan


def _step_terms(X: list[np.ndarray], step: tuple, p: TrackingParams) -> tuple[np.ndarray, np.ndarray | None]:
    """(pair (K_{n-1}, K_n), tri (K_{n-2}, K_{n-1}, K_n) or None) of one planned step."""
    n, gap_s, first_order, coef, w = step
    xi, xj = X[n - 1][:, :N_P], X[n][:, :N_P]
    pair = _L_cost(X[n - 1][:, N_P], X[n][:, N_P], gap_s, p)
    if first_order:
        pair = pair + _first_order(xi, xj, gap_s, p)
    tri = None
    if coef is not None:
        tri = _triples(X[n - 2][:, :N_P], xi, xj, coef, w, float(p.gate(N_P)))
    return pair, tri


class _Steps:
    """The motion terms (:func:`_step_terms`) of every planned step of one candidate sequence,
    computed on first use and kept while they fit in ``max_bytes``: they do not depend on the
    unary costs or on L_ref, so the choices at several L_ref and the min-marginals of one
    sequence share them."""

    def __init__(self, X: list[np.ndarray], nz: list[int], p: TrackingParams, max_bytes: int = 256 << 20):
        self.X, self.p = X, p
        self.plan = _step_plan(nz, p)
        self._kept: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._room = max_bytes

    def __call__(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(pair, tri) of step n (between non-empty frames n - 1 and n)."""
        got = self._kept.get(n)
        if got is None:
            got = _step_terms(self.X, self.plan[n - 1], self.p)
            size = got[0].nbytes + (got[1].nbytes if got[1] is not None else 0)
            if size <= self._room:
                self._kept[n] = got
                self._room -= size
        return got


def _forward(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams, keep: bool = False,
             steps: _Steps | None = None) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Forward pass: ``D[i, j]`` the cheapest cost of a path ending (i at n-1, j at n), with its
    back pointers (h at n-2, -1 where the step has no triple). Returns (back pointers per step,
    the last D, every D when ``keep``). Needs len(nz) >= 2. ``steps``: the sequence's motion
    terms, shared between calls (None: computed here)."""
    steps = steps if steps is not None else _Steps(X, nz, p, max_bytes=0)
    D = None
    back: list[np.ndarray] = []
    Ds: list[np.ndarray] = []
    for step in steps.plan:
        n = step[0]
        pair, tri = steps(n)
        if n == 1:
            D_new = U[0][:, None] + pair + U[1][None, :]
            bp = np.full(D_new.shape, -1, dtype=int)
        elif tri is None:
            best_h = np.argmin(D, axis=0)            # (Ki,)
            D_new = D[best_h, np.arange(D.shape[1])][:, None] + pair + U[n][None, :]
            bp = np.repeat(best_h[:, None], X[n].shape[0], axis=1)
        else:
            tot = D[:, :, None] + tri                 # (Kh, Ki, Kj)
            bp = np.argmin(tot, axis=0)
            D_new = np.take_along_axis(tot, bp[None], axis=0)[0] + pair + U[n][None, :]
        back.append(bp)
        D = D_new
        if keep:
            Ds.append(D)
    return back, D, Ds


def _viterbi(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams,
             steps: _Steps | None = None) -> tuple[list[int], float]:
    """Second-order Viterbi over the non-empty frames ``nz``; returns (indices, path cost)."""
    if len(nz) == 1:
        k = int(np.argmin(U[0]))
        return [k], float(U[0][k])
    back, D, _ = _forward(X, U, nz, p, steps=steps)
    i, j = np.unravel_index(int(np.argmin(D)), D.shape)
    idx = [0] * len(nz)
    idx[-1], idx[-2] = int(j), int(i)
    for n in range(len(nz) - 1, 1, -1):
        h = int(back[n - 1][idx[n - 1], idx[n]])
        idx[n - 2] = h
    return idx, float(D[i, j])


def _min_marginals(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams,
                   steps: _Steps | None = None) -> list[np.ndarray]:
    """Per non-empty frame n, (K_n,) the cheapest cost of a whole path through each candidate.

    Forward tables ``D_n[i, j]`` (every term up to step n) plus backward tables ``B_n[i, j]``
    (the cheapest completion after step n given (i at n-1, j at n)):
    ``B_n[i, j] = min_k U_{n+1}[k] + pair_{n+1}[j, k] + tri_{n+1}[i, j, k] + B_{n+1}[j, k]``.
    """
    if len(nz) == 1:
        return [U[0].copy()]
    # the backward pass takes the triples again: kept from the forward pass when they fit (K^3 per frame)
    steps = steps if steps is not None else _Steps(X, nz, p)
    _, _, Ds = _forward(X, U, nz, p, keep=True, steps=steps)
    N = len(nz)
    B = np.zeros_like(Ds[-1])
    mm: list[np.ndarray] = [None] * N  # type: ignore[list-item]
    for n in range(N - 1, 0, -1):
        tot = Ds[n - 1] + B                          # (K_{n-1}, K_n): best path through the pair
        mm[n] = tot.min(axis=0)
        if n == 1:
            mm[0] = tot.min(axis=1)
            break
        pair, tri = steps(n)
        after = pair + U[n][None, :] + B             # (K_{n-1}, K_n): step n's terms and beyond
        if tri is None:
            B = np.broadcast_to(after.min(axis=1)[None, :], (X[n - 2].shape[0], X[n - 1].shape[0])).copy()
        else:
            B = (tri + after[None, :, :]).min(axis=2)  # (K_{n-2}, K_{n-1})
    return mm


def choose_offline(seq: Sequence[FrameCandidates], params: TrackingParams,
                   L_ref: float | None = None, *, extra_unary: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """Global choice of one candidate per frame: second-order Viterbi over the whole sequence.

    L_ref : the person's body scale if known (e.g. from ``tracker.choose.proportions``). By default
        the Viterbi runs once per peak of :func:`estimate_L_modes` and the cheapest path wins
        (a joint minimisation over the path and the constant L).

    The path cost is the sum of
    - the unary evidence of each chosen candidate (``unary_costs``) plus its distance to the
      sequence's body scale ``((L_k - L_ref) / L_std)^2`` (L is constant for one person; the
      frame-to-frame term below alone would let a slowly drifting wrong branch through),
    - the L continuity between consecutive chosen candidates ``(L_j - L_i)^2 / (2 L_std^2 + ...)``,
    - a constant-velocity (second-order) cost on each triple (h, i, j) of consecutive chosen
      candidates: the finite-difference acceleration ``a = 2 [(x_j - x_i)/dt2 - (x_i - x_h)/dt1]
      / (dt1 + dt2)`` per coordinate, scored ``a^2 / (accel_std^2 + var_noise)`` with
      ``var_noise = sigma_m^2 (c_h^2 + c_i^2 + c_j^2)`` the noise the three measurements put in
      ``a``; each triple's cost is capped at ``chi2.ppf(gate_chi2, 21)`` (one bad frame cannot
      dominate); the first step of a segment pays a first-order cost instead.
    Frames without candidates are skipped (dt1, dt2 grow); a run of more than ``max_gap_frames``
    empty frames breaks the motion terms (L continuity stays: one person).

    extra_unary : optional per frame (K,) costs added to the unary evidence (e.g.
        :func:`neck_depth_costs`); NaN counts 0.

    Returns
    -------
    (T,) int chosen index per frame, -1 where the frame has no candidate.
    """
    return OfflinePath(seq, params).choose(L_ref, extra_unary=extra_unary)[0]


class OfflinePath:
    """The offline path terms of one candidate sequence ``seq`` under ``params``, computed once:
    the non-empty frames, their candidates' states and unary costs, and the motion terms of every
    step (kept between calls, :class:`_Steps`): the choices at several L_ref (:meth:`choose`), with
    several extra unary costs, and the min-marginals (:meth:`min_marginals`) share the work."""

    def __init__(self, seq: Sequence[FrameCandidates], params: TrackingParams) -> None:
        self.seq, self.params = seq, params
        self.nz = [t for t in range(len(seq)) if len(seq[t]) > 0]
        self.X = [_cand_z(seq[t]) for t in self.nz]
        self.U = [unary_costs(seq[t], params) for t in self.nz]
        self.steps = _Steps(self.X, self.nz, params)

    def unary(self, extra_unary: Sequence[np.ndarray] | None) -> list[np.ndarray]:
        """The non-empty frames' unary costs plus ``extra_unary`` (per frame (K,), NaN counts 0; None: none)."""
        if extra_unary is None:
            return self.U
        return [u + np.nan_to_num(np.asarray(extra_unary[t], dtype=np.float64), nan=0.0)
                for u, t in zip(self.U, self.nz)]

    def choose(self, L_ref: float | None = None, *, extra_unary: Sequence[np.ndarray] | None = None
               ) -> tuple[np.ndarray, float, float]:
        """:func:`choose_offline`'s (T,) chosen index per frame (-1: none), the path cost (a negative
        log-likelihood, comparable between candidate sets of the same measurements) and the L_ref it used."""
        p, nz = self.params, self.nz
        out = np.full(len(self.seq), -1, dtype=int)
        if not nz:
            return out, float("inf"), float("nan")
        U0 = self.unary(extra_unary)
        refs = [L_ref] if L_ref is not None else list(estimate_L_modes(self.seq, p))
        best: tuple[float, list[int], float] | None = None
        for ref in refs or [np.nan]:
            idx, cost = _viterbi(self.X, _with_L_ref(self.X, U0, ref, p), nz, p, self.steps)
            log.debug("offline choice with L_ref = %.4f: path cost %.1f", ref, cost)
            if best is None or cost < best[0]:
                best = (cost, idx, float(ref))
        for n, t in enumerate(nz):
            out[t] = best[1][n]
        return out, best[0], best[2]

    def min_marginals(self, L_ref: float, *, extra_unary: Sequence[np.ndarray] | None = None) -> list[np.ndarray]:
        """Per frame (K,) the cost of the cheapest whole path (the :func:`choose_offline` objective at
        ``L_ref``) through each candidate; empty arrays for frames without candidates. The minimum
        over any frame's array is the cost of the chosen path."""
        out = [np.zeros(0) for _ in self.seq]
        if not self.nz:
            return out
        U = _with_L_ref(self.X, self.unary(extra_unary), float(L_ref), self.params)
        mm = _min_marginals(self.X, U, self.nz, self.params, self.steps)
        for n, t in enumerate(self.nz):
            out[t] = mm[n]
        return out


def _with_L_ref(X: list[np.ndarray], U0: list[np.ndarray], ref: float, p: TrackingParams) -> list[np.ndarray]:
    """Unary costs plus each candidate's distance to the sequence's body scale, ((L - ref) / L_std)^2."""
    out = []
    for x, u in zip(X, U0):
        dL = (x[:, N_P] - ref) / p.L_std
        out.append(u + np.where(np.isfinite(dL), dL * dL, 0.0))
    return out


@dataclass(frozen=True, eq=False)
class RunnerUps:
    """Per frame, the best whole path through a pose distinct from the chosen one (the runner-up).

    index : (T,) int the runner-up candidate (the distinct candidate of least min-marginal cost;
        the first one on ties), -1 where the frame has no choice or no distinct candidate.
    margin : (T,) its min-marginal cost minus the chosen path's, in the path cost's units (-2 ln of
        a likelihood ratio: 2 = e^1 : 1 against, 9.2 = 100 : 1; a small margin is an ambiguous frame);
        ``inf`` where no distinct candidate exists, NaN where the frame has no choice.
    distance_m : (T,) the largest joint distance between the runner-up and the choice, metres
        (joints missing in either left out), NaN where there is no runner-up.
    """

    index: np.ndarray
    margin: np.ndarray
    distance_m: np.ndarray

    def uncertain(self, max_margin: float) -> np.ndarray:
        """(T,) bool: a runner-up exists and its margin is below ``max_margin``."""
        return (self.index >= 0) & (np.nan_to_num(self.margin, nan=np.inf) < max_margin)


def runner_ups(seq: Sequence[FrameCandidates], index: Sequence[int], mm: Sequence[np.ndarray], *,
               distinct_m: float = 0.05) -> RunnerUps:
    """The runner-up of each frame's choice from the min-marginal costs ``mm``
    (:meth:`OfflinePath.min_marginals`; per frame (K,)): among the candidates with some joint more than
    ``distinct_m`` metres from the chosen one, the one of least min-marginal cost."""
    T = len(seq)
    out = RunnerUps(np.full(T, -1, dtype=int), np.full(T, np.nan), np.full(T, np.nan))
    for t, (c, k) in enumerate(zip(seq, index)):
        if k < 0 or len(c) == 0:
            continue
        d = np.linalg.norm(c.joints - c.joints[int(k)][None], axis=-1)          # (K, 7)
        far = np.nanmax(np.where(np.isfinite(d), d, 0.0), axis=1)              # (K,)
        distinct = far > distinct_m
        if not distinct.any():
            out.margin[t] = np.inf
            continue
        r = int(np.flatnonzero(distinct)[np.argmin(mm[t][distinct])])
        out.index[t] = r
        out.margin[t] = float(mm[t][r] - mm[t][int(k)])
        out.distance_m[t] = float(far[r])
    return out


def chosen_joints(seq: Sequence[FrameCandidates], index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 7, 3) joints of the chosen candidates (NaN where index is -1) and valid (T,) bool."""
    T = len(seq)
    out = np.full((T, N_J, 3), np.nan)
    for t, k in enumerate(np.asarray(index)):
        if k >= 0:
            out[t] = seq[t].joints[k]
    return out, np.asarray(index) >= 0
