"""Self-calibration of one person's bone proportions and body scale L from the sequence itself.

The paper's proportions fit anatomy, not a 2D detector's keypoints; one estimator per mode:

- ``all-views``: the bone lengths of the triangulated joints, median over frames
  (:func:`estimate_proportions_from_points`);
- ``primary``: the two free ratios (forearm / shoulder width, upper arm / shoulder width) that let
  the most frames close the chain at one L, from the primary view's rays and the wrist depths
  (:func:`estimate_proportions_from_chains`).

A length is ``L * m``; unless a height is given, the estimate keeps the reference proportions'
chain total ``2 forearm + 2 upper arm + shoulder width``, so L stays comparable with the reference's.
Both return a :class:`ProportionsReport` (:func:`format_report`). Pure: numpy and a numba loop
(``agreement_kernel``); the solver is passed in.
"""

from __future__ import annotations

import logging
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tracker.choose.agreement_kernel import nearest_costs
from tracker.choose.proportion_prior import ProportionPrior, gaussian_map, ratio_bones
from tracker.choose.scale_prior import ScalePrior, points_L_log_std, weighted_spread
from tracker.errors import InputError
from tracker.geometry.skeleton import REFERENCE_HEIGHT_CM, HeightRange, Joint, Proportions

log = logging.getLogger(__name__)

J = Joint
#: (name, [(a, b), ...] joint pairs pooled for that bone: right and left are symmetric)
BONE_PAIRS: tuple[tuple[str, tuple[tuple[int, int], ...]], ...] = (
    ("forearm", ((J.R_WRIST, J.R_ELBOW), (J.L_WRIST, J.L_ELBOW))),
    ("upper_arm", ((J.R_ELBOW, J.R_SHOULDER), (J.L_ELBOW, J.L_SHOULDER))),
    ("shoulder_width", ((J.R_SHOULDER, J.L_SHOULDER),)),
)


@dataclass(frozen=True, eq=False)
class ProportionsReport:
    """What a proportions calibration found: the proportions (cm at L = 1), L (height / 180 cm,
    NaN: no estimate), the defaults beside them, and how well the data identified them."""

    method: str                     # "points" (all-views) or "chains" (primary)
    proportions: Proportions
    L: float
    defaults: Proportions
    n_frames: int                   # frames the estimate used
    #: the method's diagnostics: points, per bone (median_m, robust_std_m, iqr_m, n, asymmetry);
    #: chains, the search's (objective, objective_defaults, inlier_fraction, ratios, evaluations)
    spread: Mapping[str, Any] = field(default_factory=dict)
    identified: bool = True         # with a prior: the data identified the proportions (else its median is kept)
    reason: str = ""                # why not ("" when identified)
    prior_sigma: float | None = None  # with a prior: the data's (points) or the MAP's (chains) sigmas from it
    map_sigma: float | None = None    # points with a prior: the estimate's sigmas from the prior
    rejected_sigma: float | None = None  # chains, the prior kept: the rejected MAP's sigmas
    evidence: float | None = None     # chains with a prior: (cost(prior) - cost(MAP)) / tau
    tau: float | None = None          # chains with a prior: the data cost's overdispersion
    L_prior: float | None = None      # chains with a prior: the L the prior's ratios agree on
    L_data: float | None = None       # points with a scale prior: the measured chain total's L (L is the MAP)
    L_data_log_std: float | None = None  # its log 1-sigma
    L_prior_sigma: float | None = None   # L_data's signed distance from the scale prior, sigmas
    bone_rel_spread: float | None = None  # points: the bones' relative spread, weighted by their share


def _chain_total(f: float, u: float, s: float) -> float:
    """The scale convention's chain total ``2 forearm + 2 upper arm + shoulder width``."""
    return 2.0 * f + 2.0 * u + s


def _chain_total_cm(p: Proportions) -> float:
    return _chain_total(p.forearm_cm, p.upper_arm_cm, p.shoulder_width_cm)


def scaled_proportions(lengths_m: np.ndarray, reference: Proportions, height_cm: float | None) -> tuple[Proportions, float]:
    """(forearm, upper arm, shoulder) lengths in metres -> (Proportions at L = 1, L)."""
    f, u, s = (float(v) for v in lengths_m)
    if height_cm is not None:
        L = height_cm / REFERENCE_HEIGHT_CM
    else:
        L = _chain_total(f, u, s) * 100.0 / _chain_total_cm(reference)
    return Proportions(f * 100.0 / L, u * 100.0 / L, s * 100.0 / L), L


def format_report(report: ProportionsReport) -> str:
    """Multi-line text of a proportions report: estimate beside the defaults, and whether the
    data identified it (:func:`identifiability_line`)."""
    L = report.L
    scale = f"L = {L:.4f} ({L * REFERENCE_HEIGHT_CM:.1f} cm)" if np.isfinite(L) else "L: no estimate"
    lines = [f"proportions ({report.method}, {report.n_frames} frames): {scale}"]
    if report.L_data is not None:
        lines.append(f"  scale prior: the bones measure L = {report.L_data:.4f} (+-{report.L_data_log_std:.3f} in log, "
                     f"{report.L_prior_sigma:+.1f} sigma from the prior), L = {L:.4f} is the MAP")
    if report.prior_sigma is not None:   # a prior was used: say whether the data identified the proportions
        lines.append("  " + identifiability_line(report))
    for name in ("forearm", "upper_arm", "shoulder_width"):
        e, d = getattr(report.proportions, f"{name}_cm"), getattr(report.defaults, f"{name}_cm")
        lines.append(f"  {name:<15s} {e:7.2f} cm at L=1   (default {d:.2f}, x{e / d:.3f})")
    return "\n".join(lines)


def identifiability_line(report: ProportionsReport) -> str:
    """One line: the calibrated proportions were identified by the data, or the prior was kept and why."""
    if report.identified:
        sigma = float("nan") if report.prior_sigma is None else report.prior_sigma
        return (f"proportions identified by the data ({report.method}, {report.n_frames} frames; "
                f"{sigma:.1f} sigma from the prior)")
    return f"proportions not identified ({report.method}): {report.reason}; the prior is kept"


# ============================================================================ all-views mode
def bone_lengths(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame bone lengths (metres): {"forearm": (T, 2) right/left, "upper_arm": (T, 2),
    "shoulder_width": (T, 1)}; NaN where a joint is missing. joints : (T, 7, 3) world metres."""
    P = np.asarray(joints, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (7, 3):
        raise InputError(f"joints must have shape (T, 7, 3), got {P.shape}")
    return {name: np.stack([np.linalg.norm(P[:, a] - P[:, b], axis=-1) for a, b in pairs], axis=1)
            for name, pairs in BONE_PAIRS}


def estimate_proportions_from_points(joints: np.ndarray, *, reference: Proportions = Proportions(),
                                     height_cm: float | None = None, min_frames: int = 3,
                                     prior: ProportionPrior | None = None, min_identify_frames: int = 10,
                                     frames_per_sample: float = 5.0, scale_prior: ScalePrior | None = None
                                     ) -> ProportionsReport:
    """Bone proportions and L from triangulated joints (``all-views`` mode).

    joints : (T, 7, 3) world metres, NaN = not triangulated. reference : the defaults (report, scale
    convention). height_cm : the person's height if known (L = height / 180). min_frames : fewest
    samples a bone needs. prior : the keypoint skeleton's ``ProportionPrior``: the ratios are the MAP
    of the measured log ratios (standard error from each bone's robust spread over ``n /
    frames_per_sample`` samples) and the prior, at the measured chain total; the prior's median is
    kept below ``min_identify_frames`` frames with every bone, or when the MAP is more than
    ``prior.max_sigma`` away on weak evidence. None: the measured medians. scale_prior : a
    ``ScalePrior`` on L: L is the MAP of the measured chain total's L (1-sigma
    ``scale_prior.points_L_log_std``) and the prior (ignored with ``height_cm``).

    Returns a ``ProportionsReport``, method "points": ``n_frames`` the frames with every bone;
    ``spread`` per bone ``median_m``, ``robust_std_m`` (1.4826 MAD), ``iqr_m``, ``n``, ``asymmetry``
    (right / left median - 1, NaN for the shoulder width); ``bone_rel_spread``; with a prior
    ``identified``, ``reason``, ``prior_sigma``, ``map_sigma``; with a scale prior ``L_data``,
    ``L_data_log_std``, ``L_prior_sigma``. InputError: bad shape, or a bone below ``min_frames``.
    """
    bl = bone_lengths(joints)
    med, spread = [], {}
    for name, _ in BONE_PAIRS:
        x = bl[name]
        pooled = x[np.isfinite(x)]
        if pooled.size < min_frames:
            raise InputError(f"bone {name}: {pooled.size} measured samples, need at least {min_frames}")
        m = float(np.median(pooled))
        q1, q3 = np.percentile(pooled, [25, 75])
        asym = np.nan
        if x.shape[1] == 2 and np.isfinite(x[:, 0]).any() and np.isfinite(x[:, 1]).any():
            asym = float(np.nanmedian(x[:, 0]) / np.nanmedian(x[:, 1]) - 1.0)
        spread[name] = {"median_m": m, "robust_std_m": float(1.4826 * np.median(np.abs(pooled - m))),
                        "iqr_m": float(q3 - q1), "n": int(pooled.size), "asymmetry": asym}
        med.append(m)
    n_all = int(np.sum(np.all(np.isfinite(np.concatenate([bl[n] for n, _ in BONE_PAIRS], axis=1)), axis=1)))
    extra: dict = {}
    if prior is not None:
        med, extra = _points_within_prior(np.array(med), spread, n_all, prior, min_identify_frames, frames_per_sample)
    est, L = scaled_proportions(np.array(med), reference, height_cm)
    rel = [spread[n]["robust_std_m"] / spread[n]["median_m"] for n, _ in BONE_PAIRS]
    shares = [2.0 * med[0], 2.0 * med[1], med[2]]
    extra = {**extra, "bone_rel_spread": weighted_spread(rel, shares)}
    if scale_prior is not None and height_cm is None:
        sd = points_L_log_std(rel, [spread[n]["n"] for n, _ in BONE_PAIRS], shares, frames_per_sample)
        extra = {**extra, "L_data": L, "L_data_log_std": sd, "L_prior_sigma": float(scale_prior.sigma(L))}
        L = scale_prior.map_L(L, sd)
    report = ProportionsReport("points", est, float(L), reference, n_all, spread, **extra)
    log.info("%s", format_report(report))
    return report


def _points_within_prior(med: np.ndarray, spread: dict, n_all: int, prior: ProportionPrior, min_identify: int,
                         frames_per_sample: float) -> tuple[np.ndarray, dict]:
    """The measured median bones (3,) metres -> (the bones with the MAP or the prior's ratios and
    the same chain total (3,) metres, the report's identifiability entries)."""
    rel = []
    for name, _ in BONE_PAIRS:
        sp = spread[name]
        rel.append(sp["robust_std_m"] / sp["median_m"] / np.sqrt(max(sp["n"] / frames_per_sample, 1.0)))
    rf, ru, rs = (max(float(r), 1e-6) for r in rel)
    data_cov = np.array([[rf ** 2 + rs ** 2, rs ** 2], [rs ** 2, ru ** 2 + rs ** 2]])
    data_log = np.log(med[:2] / med[2])
    est_log = gaussian_map(data_log, data_cov, prior)
    data_sigma, map_sigma = float(prior.sigma(data_log)), float(prior.sigma(est_log))
    weak = np.sqrt(data_cov[0, 0]) > 0.5 * np.sqrt(prior.cov_log[0, 0])
    reason = ""
    if n_all < min_identify:
        reason = f"only {n_all} frames with every bone measured (need {min_identify})"
    elif map_sigma > prior.max_sigma and weak:
        reason = (f"the estimate is {map_sigma:.1f} sigma from the prior (more than {prior.max_sigma:g}) on weak "
                  f"evidence (standard error of the forearm ratio {np.sqrt(data_cov[0, 0]):.2f} in log)")
    if reason:
        est_log = prior.mean_log
        # a designed outcome, not a fault: the summary's calibration line says it (run.offline.calibration_summary)
        log.info("proportions not identified (points): %s; keeping the prior", reason)
    r = np.exp(est_log)
    return np.array(ratio_bones(r[0], r[1], _chain_total(*med))), {
        "identified": not reason, "reason": reason, "prior_sigma": data_sigma, "map_sigma": float(prior.sigma(est_log))}


# ============================================================================ primary mode
def _chain_m(ratio_f: float, ratio_u: float, total_cm: float) -> np.ndarray:
    """(5,) chain bone lengths at L = 1 in metres for forearm / shoulder and upper arm / shoulder
    ratios, scaled so that 2 f + 2 u + s = total_cm."""
    f, u, s = ratio_bones(ratio_f, ratio_u, total_cm)
    return np.array([f, u, s, u, f]) / 100.0


def _frame_L_candidates(roots, near_miss_m: float) -> np.ndarray:
    """(F, K) every root L of every branch per frame, plus the closest approach of branches
    without a root when it is below near_miss_m (noisy rays often leave the true branch
    just short); NaN-padded."""
    L = np.asarray(roots.L, dtype=np.float64)
    F = L.shape[0]
    L = L.reshape(F, -1)
    best_L = getattr(roots, "best_L", None)
    best_res = getattr(roots, "best_residual", None)
    if best_L is not None and best_res is not None and near_miss_m > 0:
        n_roots = np.asarray(roots.n_roots).reshape(F, -1)
        bl = np.asarray(best_L, dtype=np.float64).reshape(F, -1)
        br = np.asarray(best_res, dtype=np.float64).reshape(F, -1)
        extra = np.where((n_roots == 0) & (br < near_miss_m), bl, np.nan)
        L = np.concatenate([L, extra], axis=1)
    return L


def _agreement(Lc: np.ndarray, L_grid: np.ndarray, rel_std: float, cap: float,
               lg: np.ndarray | None = None) -> tuple[float, float, np.ndarray]:
    """Robust cost of the frames agreeing on one L: min over L* of sum over frames of
    min(min_k ((log L_k - log L*) / rel_std)^2, cap). Returns (cost, L*, per-frame cost).

    NaN and non-positive L are left out of their frame. The per-frame, per-grid costs come from
    :func:`tracker.choose.agreement_kernel.nearest_costs` (one numba loop); ``lg``: ``log(L_grid)``
    when the caller keeps it (None: computed here).
    """
    lg = np.log(L_grid) if lg is None else lg
    F, K = Lc.shape
    if F == 0 or K == 0:
        return float(cap * F), float(L_grid[0]), np.full(F, cap)
    ok = np.isfinite(Lc) & (Lc > 0)
    per = nearest_costs(np.log(np.where(ok, Lc, 1.0)), ok, lg, float(rel_std), float(cap))
    tot = per.sum(axis=0)
    g = int(np.argmin(tot))
    return float(tot[g]), float(L_grid[g]), per[:, g].copy()


def _usable_frames(frames_inputs: Sequence, max_frames: int) -> tuple[np.ndarray, ...]:
    """(A (F, 3), B (F, 3), O (F, 4, 3), D (F, 4, 3)): the wrists (world metres) and the primary
    view's rays of the frames without NaN, at most ``max_frames`` evenly spaced ones. Raises
    InputError on a badly shaped entry or fewer than 5 usable frames."""
    A, B, O, D = [], [], [], []
    for fi in frames_inputs:
        a, b, o, d = (np.asarray(v, dtype=np.float64) for v in fi)
        if a.shape != (3,) or b.shape != (3,) or o.shape != (4, 3) or d.shape != (4, 3):
            raise InputError(f"frames_inputs entries must be (3,), (3,), (4, 3), (4, 3); got "
                             f"{a.shape}, {b.shape}, {o.shape}, {d.shape}")
        if all(np.all(np.isfinite(v)) for v in (a, b, o, d)):
            A.append(a); B.append(b); O.append(o); D.append(d)
    if len(A) < 5:
        raise InputError(f"proportions from chains need at least 5 frames with both wrists and all four "
                         f"inner joints seen, got {len(A)}")
    sel = np.unique(np.linspace(0, len(A) - 1, min(max_frames, len(A))).round().astype(int))
    A, B, O, D = (np.stack(v)[sel] for v in (A, B, O, D))
    return A, B, O, D


#: the proportion search solves a ratio pair's frames in these cumulative shares (interleaved frames):
#: a pair whose cost on the frames solved so far already exceeds what it must beat is dropped there
#: (exact: a frame's capped cost is >= 0, so a subset's agreement cost bounds the whole one from below)
SEARCH_STAGES = (1 / 6, 1 / 3, 2 / 3, 1.0)


class _ChainAgreement:
    """Cached score of a log-ratio offset ``lr`` (2,) (log of forearm / shoulder and upper arm /
    shoulder over the defaults' ``r0`` (2,)): ``self(lr, rel_std)`` -> :func:`_agreement`'s (cost,
    L, per-frame cost (F,)) of the closing L values (:func:`_frame_L_candidates`) that ``solve_fn``
    finds on the frames (A, B, O, D) at those ratios, chain total ``total`` cm, over ``L_range``
    and the (G,) ``L_grid``. The solver runs once per ``lr`` and frame, in the stages of
    ``SEARCH_STAGES``: ``self.partial(lr, rel_std, s)`` is the agreement cost on the frames of the
    first ``s + 1`` stages, a lower bound of the full cost (the last stage is the full cost)."""

    def __init__(self, solve_fn: Callable, frames: tuple, r0: np.ndarray, total: float, L_range: tuple,
                 L_grid: np.ndarray, near_miss_m: float, cap: float):
        self.solve_fn, self.frames, self.r0, self.total = solve_fn, frames, r0, total
        # blocks(tasks) -> [self.block(t) for t in tasks], perhaps in parallel (``fetch``)
        self.blocks: Callable[[list], list] = lambda tasks: [self.block(t) for t in tasks]
        self.L_range, self.L_grid, self.near_miss_m, self.cap = L_range, L_grid, near_miss_m, cap
        self.lg = np.log(L_grid)
        F = len(frames[0])
        # frames in an interleaved order (every 6th first), cut into the stages' cumulative counts
        order = np.argsort(np.arange(F) % 6, kind="stable")
        ends = sorted({max(1, int(round(F * q))) for q in SEARCH_STAGES} | {F})
        self.stage_rows = [order[:e] for e in ends]
        self.cache: dict[tuple, tuple[float, float, np.ndarray]] = {}
        self.Lc_cache: dict[tuple, np.ndarray] = {}       # full (F, K) closing L candidates per lr
        self.part_cache: dict[tuple, list] = {}           # per lr: the solved stages' (rows, (n, K)) blocks
        self.bound_cache: dict[tuple, float] = {}

    @property
    def n_stages(self) -> int:
        return len(self.stage_rows)

    @staticmethod
    def _key(lr) -> tuple:
        return (round(float(lr[0]), 12), round(float(lr[1]), 12))

    def _stage_block(self, lr, k: int) -> np.ndarray:
        """(n, K) closing L candidates of the frames that stage ``k`` adds, at log-ratios ``lr``."""
        new = self.stage_rows[k][len(self.stage_rows[k - 1]) if k else 0:]
        rf, ru = self.r0 * np.exp(np.asarray(lr, dtype=np.float64))
        A, B, O, D = (v[new] for v in self.frames)
        roots = self.solve_fn(A, B, O, D, _chain_m(rf, ru, self.total), self.L_range)
        return _frame_L_candidates(roots, self.near_miss_m)

    def block(self, task: tuple) -> np.ndarray:
        """:meth:`_stage_block` of ``task`` = (lr, stage): pure, the unit of work of ``blocks``."""
        return self._stage_block(task[0], task[1])

    def has(self, lr, stage: int) -> bool:
        """Whether the block of ``stage`` at ``lr`` is solved (stages are solved in order)."""
        return len(self.part_cache.get(self._key(lr), ())) > stage

    def _solved(self, lr, stage: int) -> np.ndarray:
        """(n, K) closing L candidates of the frames ``stage_rows[stage]`` (in that order)."""
        key = self._key(lr)
        parts = self.part_cache.setdefault(key, [])
        while len(parts) <= stage:
            parts.append(self._stage_block(lr, len(parts)))
        return np.concatenate(parts[:stage + 1], axis=0)

    def fetch(self, points: list, stage: int) -> None:
        """The block of ``stage`` solved through ``blocks`` for each point of ``points`` whose earlier
        stages are solved and this one is not: the blocks :meth:`_solved` would compute one by one
        (a parallel ``blocks`` takes them side by side; the results are the same)."""
        todo, seen = [], set()
        for p in points:
            key = self._key(p)
            if len(self.part_cache.get(key, ())) == stage and key not in seen:
                seen.add(key)
                todo.append(p)
        for p, block in zip(todo, self.blocks([(q, stage) for q in todo])):
            self.part_cache.setdefault(self._key(p), []).append(block)

    def partial(self, lr, rel_std: float, stage: int) -> float:
        """The agreement cost on the frames of stages 0..``stage`` (the last stage: the full cost)."""
        if stage >= self.n_stages - 1:
            return self(lr, rel_std)[0]
        key = self._key(lr) + (rel_std, stage)
        if key not in self.bound_cache:
            self.bound_cache[key] = _agreement(self._solved(lr, stage), self.L_grid, rel_std, self.cap, self.lg)[0]
        return self.bound_cache[key]

    def __call__(self, lr, rel_std: float) -> tuple[float, float, np.ndarray]:
        key = self._key(lr)
        if key not in self.Lc_cache:
            # the frames back in their own order: the full cost is the one a single solve gives
            Lc = self._solved(lr, self.n_stages - 1)
            full = np.empty_like(Lc)
            full[self.stage_rows[-1]] = Lc
            self.Lc_cache[key] = full
        if key + (rel_std,) not in self.cache:
            self.cache[key + (rel_std,)] = _agreement(self.Lc_cache[key], self.L_grid, rel_std, self.cap, self.lg)
        return self.cache[key + (rel_std,)]


#: the proportion search solves a stage's blocks ahead for up to this many points in the order it
#: visits them (those whose bound so far stays within reach), so a parallel ``blocks`` has work for two
LOOKAHEAD = 24


def _cheapest(evaluate: _ChainAgreement, points: list, rel: float, n: int, tau: float,
              penalty: Callable | None) -> list[tuple]:
    """``sorted((cost / tau + penalty(p), p) for p in points)[:n]``, the full cost computed only for
    the points whose partial costs (``evaluate.partial``, lower bounds) stay within the n-th best
    objective found so far. The blocks a stage needs are fetched ahead (``evaluate.fetch``) for the
    next ``LOOKAHEAD`` points that the bound does not yet exclude: some are solved in vain, none
    changes a decision."""
    pens = [float(penalty(np.asarray(p))) if penalty is not None else 0.0 for p in points]
    last = evaluate.n_stages - 1
    evaluate.fetch(points, 0)
    first = sorted((evaluate.partial(p, rel, 0) / tau + pens[i], i) for i, p in enumerate(points))
    done: list[tuple] = []

    def within(lb: float, thr: float) -> bool:
        # a margin for the partial and the full sum's roundings (both sum non-negative costs)
        return lb <= thr + 1e-9 * (1.0 + abs(thr))

    for pos, (lb, i) in enumerate(first):
        p = points[i]
        thr = sorted(done)[n - 1][0] if len(done) >= n else np.inf
        if not within(lb, thr):
            break
        for s in range(1, last + 1):
            if not evaluate.has(p, s):
                ahead = [points[j] for _, j in first[pos:pos + LOOKAHEAD]
                         if evaluate.has(points[j], s - 1) and not evaluate.has(points[j], s)
                         and within(evaluate.partial(points[j], rel, s - 1) / tau + pens[j], thr)]
                evaluate.fetch(ahead, s)
            lb = evaluate.partial(p, rel, s) / tau + pens[i]
            if s < last and not within(lb, thr):
                break
        else:
            done.append((evaluate(p, rel)[0] / tau + pens[i], p))
    return sorted(done)[:n]


def _search_ratios(evaluate: _ChainAgreement, ratio_span: float, grid: int, levels: int, n_starts: int,
                   L_rel_std: float, penalty: Callable | None = None, tau: float = 1.0) -> list[tuple]:
    """Coarse-to-fine search of the log-ratio offset (see
    :func:`estimate_proportions_from_chains`) of ``cost / tau + penalty(lr)`` (``penalty`` None: 0);
    returns each start's refined optimum (objective, data cost, L, per-frame cost (F,), lr (2,)),
    cheapest first."""
    # coarse grid with a widened tolerance (wider basins), then ``levels`` finer grids around
    # each of the best ``n_starts`` coarse points with the tolerance annealed down to L_rel_std
    def score(lr, rel):
        c = evaluate(lr, rel)[0]
        return c / tau + (float(penalty(np.asarray(lr))) if penalty is not None else 0.0)

    half = np.log(ratio_span)
    axis = np.linspace(-half, half, grid)
    coarse_std = L_rel_std * 2.0 ** min(levels, 2)
    coarse = [(x, y) for x in axis for y in axis]
    scored = _cheapest(evaluate, coarse, coarse_std, n_starts, tau, penalty)
    found = []
    for _, start in scored:
        center, h = np.array(start), axis[1] - axis[0]
        for lev in range(1, levels + 1):
            rel = L_rel_std * 2.0 ** max(min(levels, 2) - lev, 0)
            sub = np.linspace(-h, h, 5)
            cand = [(center[0] + x, center[1] + y) for x in sub for y in sub]
            center = np.array(_cheapest(evaluate, cand, rel, 1, tau, penalty)[0][1])
            h = h / 2.0
        c, Ls, per = evaluate(center, L_rel_std)
        found.append((score(center, L_rel_std), c, Ls, per, center))
    return sorted(found, key=lambda f: f[0])


def estimate_proportions_from_chains(solve_fn: Callable, frames_inputs: Sequence, defaults: Proportions = Proportions(),
                                     height_range: HeightRange = HeightRange(), *, ratio_span: float = 1.6,
                                     grid: int = 25, levels: int = 3, n_starts: int = 3, max_frames: int = 60,
                                     L_rel_std: float = 0.01, cap: float = 9.0, near_miss_m: float = 0.02,
                                     prior: ProportionPrior | None = None, min_identify_frames: int = 20,
                                     min_evidence: float = 5.99, ambiguity: float = 2.0,
                                     map_of: Callable | None = None) -> ProportionsReport:
    """Bone proportions and L from the primary view's chains (``primary`` mode).

    solve_fn : ``chain_solver.solve_chain``-like, ``solve_fn(end_a (F, 3), end_b (F, 3), origins
    (F, 4, 3), directions (F, 4, 3), bone_m (5,), L_range) -> roots`` with ``roots.L`` (F, B, R)
    NaN-padded (optionally ``n_roots``, ``best_L``, ``best_residual`` (F, B)). frames_inputs : per
    frame ``(end_a (3,), end_b (3,), origins (4, 3), directions (4, 3))``, the measured wrists (world
    metres) and the primary rays of RElbow, RShoulder, LShoulder, LElbow; frames with NaN skipped, at
    most ``max_frames`` evenly spaced. defaults : the search's start, scale convention and report.
    height_range : the L range searched, widened by 15 % each side.

    The search: the two ratios within [1 / ratio_span, ratio_span] times the defaults', on a log
    grid of ``grid`` x ``grid`` scored at 4 ``L_rel_std``, then from each of the ``n_starts`` best
    ``levels`` halved 5 x 5 grids, the tolerance annealed to ``L_rel_std`` (a frame's closing-L
    relative spread). A frame's cost is its nearest closing L's squared distance in ``L_rel_std``,
    capped at ``cap``; closest approaches below ``near_miss_m`` count as roots.

    prior : a ``ProportionPrior``: the search minimises ``cost / tau + prior.cost`` (``tau = max(1,
    min cost / F)``, the data cost's overdispersion), and keeps the prior's median ratios (with the
    L their chains agree on) when the data do not identify the proportions: fewer than
    ``min_identify_frames`` usable frames; a flat cost (the data prefer the MAP over the prior by
    less than ``min_evidence``, chi-square 2 dof 95 %); a rival optimum more than 2 prior sigmas
    away within ``ambiguity``; the MAP beyond ``prior.max_sigma``. map_of : ``map_of(fn)``, a context
    manager giving a (parallel) ``map`` for the search's solves (None: the plain loop).

    Returns a ``ProportionsReport``, method "chains": ``spread`` (``objective``,
    ``objective_defaults``, ``inlier_fraction`` within 2 ``L_rel_std``, ``ratios``); with a prior
    ``identified``, ``reason``, ``prior_sigma``, ``evidence``, ``tau``, ``L_prior``. InputError below
    5 usable frames (with a prior: the prior's proportions, L NaN).
    """
    total = _chain_total_cm(defaults)
    if prior is not None:
        n_usable = _count_usable(frames_inputs)
        if n_usable < 5:
            return _prior_kept(prior, defaults, total, np.nan, n_usable,
                               f"only {n_usable} usable frames (need {min_identify_frames})")
    A, B, O, D = _usable_frames(frames_inputs, max_frames)
    Lmin, Lmax = height_range.L_range
    L_range = (Lmin / 1.15, Lmax * 1.15)
    L_grid = np.exp(np.arange(np.log(L_range[0]), np.log(L_range[1]), L_rel_std / 4.0))
    r0 = np.array([defaults.forearm_cm, defaults.upper_arm_cm]) / defaults.shoulder_width_cm
    evaluate = _ChainAgreement(solve_fn, (A, B, O, D), r0, total, L_range, L_grid, near_miss_m, cap)
    with (map_of(evaluate.block) if map_of is not None else nullcontext(None)) as blocks:
        if blocks is not None:
            evaluate.blocks = blocks
        found = _search_ratios(evaluate, ratio_span, grid, levels, n_starts, L_rel_std)
        extra: dict = {}
        if prior is not None:
            found, extra = _chains_within_prior(evaluate, found, prior, np.log(r0), len(A), L_rel_std,
                                                (ratio_span, grid, levels, n_starts), min_identify_frames,
                                                min_evidence, ambiguity)
            if not extra["identified"]:
                return _prior_kept(prior, defaults, total, extra.pop("L_prior"), len(A), extra.pop("reason"),
                                   **extra)
        c_def, _, _ = evaluate((0.0, 0.0), L_rel_std)
    return _chains_report(found[0], r0, total, defaults, len(A), c_def, evaluate, extra)


def _chains_report(best: tuple, r0: np.ndarray, total: float, defaults: Proportions, n_frames: int, c_def: float,
                   evaluate: _ChainAgreement, extra: dict) -> ProportionsReport:
    """:func:`estimate_proportions_from_chains`' report of the search's ``best`` (start, cost, L,
    per-frame costs, log ratios to ``r0``); ``c_def`` the defaults' cost, ``extra`` the prior's keys."""
    _, cost, L, per, lr = best
    rf, ru = r0 * np.exp(lr)
    m = _chain_m(rf, ru, total) * 100.0
    est = Proportions(float(m[0]), float(m[1]), float(m[2]))
    inlier = float(np.mean(per <= 4.0))
    spread = {"objective": cost, "objective_defaults": c_def, "inlier_fraction": inlier,
              "ratios": (float(rf), float(ru)), "evaluations": len(evaluate.Lc_cache),
              "partial_evaluations": len(evaluate.part_cache)}
    report = ProportionsReport("chains", est, float(L), defaults, int(n_frames), spread, **extra)
    log.info("%s", format_report(report))
    return report


def _count_usable(frames_inputs: Sequence) -> int:
    return sum(all(np.all(np.isfinite(np.asarray(v, dtype=np.float64))) for v in fi) for fi in frames_inputs)


def _prior_kept(prior: ProportionPrior, defaults: Proportions, total: float, L: float, n: int, reason: str,
                **extra) -> ProportionsReport:
    """The report of a chain calibration that keeps the prior's median ratios (chain total ``total`` cm)."""
    est = prior.proportions(total)
    rejected = extra.pop("prior_sigma", None)
    extra.pop("identified", None)
    report = ProportionsReport("chains", est, float(L), defaults, int(n), {}, **extra, identified=False,
                               reason=reason, prior_sigma=0.0, rejected_sigma=rejected)
    # a designed outcome, not a fault: the summary's calibration line says it (run.offline.calibration_summary)
    log.info("proportions not identified (chains, %d frames): %s; keeping the prior (forearm %.2f, upper arm "
                "%.2f, shoulder width %.2f cm at L = 1)", n, reason, est.forearm_cm, est.upper_arm_cm,
                est.shoulder_width_cm)
    log.info("%s", format_report(report))
    return report


def _chains_within_prior(evaluate: _ChainAgreement, found: list, prior: ProportionPrior, log_r0: np.ndarray, F: int,
                         L_rel_std: float, search: tuple, min_identify: int, min_evidence: float,
                         ambiguity: float) -> tuple[list, dict]:
    """The MAP search of :func:`estimate_proportions_from_chains` and its identifiability verdict:
    (the MAP search's optima, cheapest first; the report's entries, with ``L_prior`` the L the prior's
    ratios agree on)."""
    tau = max(1.0, found[0][1] / max(F, 1))

    def penalty(lr):
        return prior.cost(log_r0 + lr)

    found = _search_ratios(evaluate, *search, L_rel_std, penalty=penalty, tau=tau)
    lr_prior = prior.mean_log - log_r0
    c_prior, L_prior, _ = evaluate(lr_prior, L_rel_std)
    obj, cost, _, _, lr = found[0]
    evidence = (c_prior - cost) / tau
    sigma = float(prior.sigma(log_r0 + lr))
    rivals = [f for f in found[1:] if f[0] - obj < ambiguity
              and np.sqrt(prior.cost(prior.mean_log + f[4] - lr)) > 2.0]
    reason = ""
    if F < min_identify:
        reason = f"only {F} usable frames (need {min_identify})"
    elif evidence < min_evidence:
        reason = f"flat cost: the data prefer the estimate over the prior by {evidence:.1f} (< {min_evidence:g})"
    elif rivals:
        other = prior.sigma(log_r0 + rivals[0][4])
        reason = (f"multi-modal cost: an optimum {float(other):.1f} sigma from the prior is within "
                  f"{rivals[0][0] - obj:.1f} of the best")
    elif sigma > prior.max_sigma:
        reason = f"the estimate is {sigma:.1f} sigma from the prior (more than {prior.max_sigma:g})"
    return found, {"identified": not reason, "reason": reason, "prior_sigma": sigma, "evidence": float(evidence),
                   "tau": float(tau), "L_prior": float(L_prior)}
