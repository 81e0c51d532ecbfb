"""One frame's measurement -> every candidate skeleton (each root of each branch).

Splits the upper-limb chain at the fixed joints (wrists, N, triangulated joints), solves each
end-determined piece with ``chain_solver.solve_chain``, the free side of an occluded frame with
``chain_solver.solve_open_chain``, and combines the pieces. Pure: arrays in, arrays out, world
metres. Branch labels: one character per joint placed by the solver, in chain order
(``+`` far root along its ray, ``-`` near root, ``T`` triangulated), sides joined by ``|``.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from dataclasses import dataclass, replace

import numpy as np

from tracker.choose.hand_segment import (
    DEFAULT_HAND_CM,
    L_HAND,
    R_HAND,
    hand_path,
    place_combined_wrists,
    wrist_bend_check,
)
from tracker.geometry import chain_solver
from tracker.geometry.camera import Camera
from tracker.geometry.chain_open import open_chain
from tracker.geometry.plausibility import JointLimits, check_pose
from tracker.geometry.skeleton import HeightRange, Joint, Proportions
from tracker.measure.measurement import Measurement
from tracker.types import FrameCandidates

J = Joint
#: the full chain P0..P5 and the two half chains wrist -> elbow -> shoulder -> N
FULL_CHAIN = (J.R_WRIST, J.R_ELBOW, J.R_SHOULDER, J.L_SHOULDER, J.L_ELBOW, J.L_WRIST)
RIGHT_FROM_NECK = (J.NECK, J.R_SHOULDER, J.R_ELBOW, J.R_WRIST)
LEFT_FROM_NECK = (J.NECK, J.L_SHOULDER, J.L_ELBOW, J.L_WRIST)


@dataclass(frozen=True)
class CandidateParams:
    """Solver and plausibility settings for one recording.

    near_miss_m : a branch with no exact root still yields its closest approach as a candidate
        when that residual is below this (noisy detections often leave the true branch just short).
    """

    proportions: Proportions = Proportions()
    height: HeightRange = HeightRange()
    limits: JointLimits = JointLimits()
    residual_tol_m: float = 0.01
    near_miss_m: float = 0.05
    grid: int = 64
    L_margin: float = 0.15
    hand_cm: float = DEFAULT_HAND_CM
    L_range: tuple[float, float] | None = None
    edge_tol: float = 2e-3

    def solver_L_range(self) -> tuple[float, float]:
        """The L interval the solver searches: ``L_range`` if set, else the height range's L
        widened downwards by ``L_margin`` (a 2D detector's keypoints sit inside the anatomical
        joints, so its chain is shorter than the paper's proportions predict; never longer, so
        the top is the range's own: every L then stands for a height the range admits)."""
        if self.L_range is not None:
            return float(self.L_range[0]), float(self.L_range[1])
        lo, hi = self.height.L_range
        return lo / (1.0 + self.L_margin), hi

    def typical_L(self) -> float:
        """The body scale to start from before anything is known: the middle of ``L_range`` if
        set (e.g. ``skeleton.known_bones``), else of the height range."""
        lo, hi = self.L_range if self.L_range is not None else self.height.L_range
        return 0.5 * (float(lo) + float(hi))


@lru_cache(maxsize=256)
def _bone_m(props: Proportions, a: int, b: int, hand_cm: float = DEFAULT_HAND_CM) -> float:
    """Bone length at L = 1 in metres between adjacent joints a and b of the skeleton; a hand
    centre (``R_HAND`` / ``L_HAND``) joins its wrist by ``hand_cm``, or its elbow by forearm +
    hand when the wrist keypoint is missing (the combined bone)."""
    pair = {a, b}
    if pair in ({R_HAND, J.R_WRIST}, {L_HAND, J.L_WRIST}):
        return hand_cm / 100.0
    if pair in ({R_HAND, J.R_ELBOW}, {L_HAND, J.L_ELBOW}):
        return (props.forearm_cm + hand_cm) / 100.0
    if pair in ({J.R_WRIST, J.R_ELBOW}, {J.L_WRIST, J.L_ELBOW}):
        return props.forearm_cm / 100.0
    if pair in ({J.R_ELBOW, J.R_SHOULDER}, {J.L_ELBOW, J.L_SHOULDER}):
        return props.upper_arm_cm / 100.0
    if pair == {J.R_SHOULDER, J.L_SHOULDER}:
        return props.shoulder_width_cm / 100.0
    if pair in ({J.NECK, J.R_SHOULDER}, {J.NECK, J.L_SHOULDER}):
        return props.shoulder_width_cm / 200.0
    raise ValueError(f"joints {a} and {b} are not adjacent")


@dataclass(frozen=True, eq=False)
class _Piece:
    """Solutions of one segment: S alternatives, each setting some joints at one L."""

    joints: tuple[int, ...]       # joint indices this piece places
    points: np.ndarray            # (S, len(joints), 3)
    L: np.ndarray                 # (S,) NaN when the piece does not constrain L
    residual: np.ndarray          # (S,) metres
    weight: float                 # total bone length at L = 1 (for averaging L)
    labels: tuple[str, ...]       # (S,)


def _solve_segment(path: list[int], ends: tuple[np.ndarray, np.ndarray], meas: Measurement,
                   params: CandidateParams) -> _Piece | None:
    """End-determined piece path[0] .. path[-1] (both fixed), inner joints on their rays."""
    inner = path[1:-1]
    bone = np.array([_bone_m(params.proportions, a, b, params.hand_cm) for a, b in zip(path[:-1], path[1:])])
    a, b = ends
    if not inner:
        L = float(np.linalg.norm(a - b) / bone[0])
        return _Piece((), np.zeros((1, 0, 3)), np.array([L]), np.zeros(1), float(bone.sum()), ("",))
    o, d = meas.ray_o[inner], meas.ray_d[inner]
    if not np.all(np.isfinite(d)):
        return None
    lo, hi = params.solver_L_range()
    roots = chain_solver.solve_chain(a, b, o, d, bone, (lo, hi), grid=params.grid)
    pts, Ls, res, labels = [], [], [], []
    n_roots, L_all, res_all = roots.n_roots.tolist(), roots.L.tolist(), roots.residual.tolist()
    best_res, best_L = roots.best_residual.tolist(), roots.best_L.tolist()
    for bi, lab in enumerate(roots.branches):
        nr = n_roots[bi]
        for r in range(nr):
            pts.append(roots.joints[bi, r])
            Ls.append(L_all[bi][r])
            res.append(res_all[bi][r])
            labels.append(lab)
        if nr == 0 and best_res[bi] < params.near_miss_m:
            Lb = best_L[bi]
            if not (lo * (1 + params.edge_tol) < Lb < hi * (1 - params.edge_tol)):
                # closest approach pinned at the end of the searched range: the branch would
                # close outside it; such near misses form smooth constant-L wrong tracks
                continue
            jts, valid = open_chain(a, o, d, bone, Lb)   # inputs checked by solve_chain above
            if valid[bi]:
                pts.append(jts[bi])
                Ls.append(Lb)
                res.append(best_res[bi])
                labels.append(lab)
    if not pts:
        return None
    return _Piece(tuple(inner), np.array(pts), np.array(Ls), np.array(res), float(bone.sum()), tuple(labels))


def _solve_full_or_half(path: tuple[int, ...], fixed: np.ndarray, meas: Measurement,
                        params: CandidateParams) -> list[_Piece] | None:
    """Split a path whose two ends are fixed at every fixed inner joint; solve each piece."""
    fin = np.isfinite(fixed).all(axis=1).tolist()
    cuts = [i for i, j in enumerate(path) if fin[j]]
    if cuts[0] != 0 or cuts[-1] != len(path) - 1:
        return None
    pieces = []
    for i0, i1 in zip(cuts[:-1], cuts[1:]):
        seg = list(path[i0:i1 + 1])
        piece = _solve_segment(seg, (fixed[seg[0]], fixed[seg[-1]]), meas, params)
        if piece is None:
            return None
        pieces.append(piece)
    return pieces


def _open_piece(path: tuple[int, ...], start: np.ndarray, L: float, meas: Measurement,
                params: CandidateParams) -> _Piece | None:
    """Open chain from a fixed joint along path[1:], each on its ray, with L known; stops at the
    first joint not seen in the primary view."""
    seen = np.isfinite(meas.ray_d).all(axis=1).tolist()
    joints = []
    for j in path[1:]:
        if not seen[j]:
            break
        joints.append(j)
    if not joints:
        return _Piece((), np.zeros((1, 0, 3)), np.array([np.nan]), np.zeros(1), 0.0, ("",))
    chain = [path[0]] + joints
    bone = np.array([_bone_m(params.proportions, a, b) for a, b in zip(chain[:-1], chain[1:])])
    pts, valid = chain_solver.solve_open_chain(start, meas.ray_o[joints], meas.ray_d[joints], bone, L)
    labels = tuple("".join("+" if (k >> (len(joints) - 1 - i)) & 1 == 0 else "-" for i in range(len(joints)))
                   for k in range(pts.shape[0]))
    if not np.any(valid):
        return None
    keep = np.flatnonzero(valid)
    return _Piece(tuple(joints), pts[keep], np.full(keep.size, np.nan), np.zeros(keep.size), 0.0,
                  tuple(labels[k] for k in keep))


def _combine(pieces: list[_Piece], base: np.ndarray) -> tuple:
    """Cartesian product of the pieces -> joints (K, 7, 3), L (K,), residual (K,), labels.

    L is the pieces' bone-weighted mean L, the residual adds their disagreement. Python floats
    in numpy's order (its sums of a few terms add left to right), the joints gathered at once.
    """
    Lv = [p.L.tolist() for p in pieces]
    rv = [p.residual.tolist() for p in pieces]
    use_w = [p.weight > 0 for p in pieces]
    kept, out_L, out_r, out_lab = [], [], [], []
    for ci, combo in enumerate(itertools.product(*[range(len(p.L)) for p in pieces])):
        Ls, ws, res2 = [], [], 0.0
        for i, s in enumerate(combo):
            Li = Lv[i][s]
            if use_w[i] and math.isfinite(Li):
                Ls.append(Li)
                ws.append(pieces[i].weight)
            res2 += rv[i][s] ** 2
        if not Ls:
            continue
        num, den = Ls[0] * ws[0], ws[0]
        for Li, wi in zip(Ls[1:], ws[1:]):
            num += Li * wi
            den += wi
        L = num / den
        dis = 0.0
        for Li, wi in zip(Ls, ws):
            e = wi * (Li - L)
            dis += e * e
        res2 += dis  # disagreement between pieces, metres
        kept.append(combo)
        out_L.append(L)
        out_r.append(math.sqrt(res2))
        out_lab.append([p.labels[s] for p, s in zip(pieces, combo)])
    if not kept:
        return [], [], [], []
    idx = np.array(kept, dtype=np.intp).reshape(len(kept), len(pieces))
    out_j = np.repeat(base[None], len(kept), axis=0)
    for i, p in enumerate(pieces):
        if p.joints:
            out_j[:, list(p.joints)] = p.points[idx[:, i]]
    return list(out_j), out_L, out_r, out_lab


def _label(path: tuple[int, ...], sk_labels: list[str], pieces: list[_Piece], fin: list[bool]) -> str:
    """Per inner joint of ``path``: its sign from the piece that placed it, or T if triangulated."""
    sign = {}
    for p, lab in zip(pieces, sk_labels):
        for j, c in zip(p.joints, lab):
            sign[j] = c
    return "".join(sign[j] if j in sign else ("T" if fin[j] else "?") for j in path[1:-1])


def _closed_chain(path: tuple[int, ...], fixed: np.ndarray, base: np.ndarray, meas: Measurement,
                  params: CandidateParams) -> list[tuple[np.ndarray, float, float, str]]:
    """Every solution of a path whose ends are fixed: (skeleton (7, 3), L, residual m, label)."""
    pieces = _solve_full_or_half(path, fixed, meas, params)
    if pieces is None:
        return []
    b = base.copy()
    fin = np.isfinite(fixed).all(axis=1).tolist()
    for j in path:
        if fin[j]:
            b[j] = fixed[j]
    js, Ls, res, labs = _combine(pieces, b)
    return [(js[k], Ls[k], res[k], _label(path, labs[k], pieces, fin)) for k in range(len(js))]


def _chain_ends(meas: Measurement) -> tuple[np.ndarray, np.ndarray]:
    """The fixed joints and the base skeleton of one frame: (7, 3) each, or (9, 3) with the hand
    segment (the hands appended), world metres, NaN = not fixed."""
    fixed = meas.fixed.copy()
    base = np.full((7, 3), np.nan)
    if meas.hands is not None:
        fixed = np.concatenate([fixed, meas.hands])
        base = np.concatenate([base, meas.hands])
        if meas.hand_ends is not None:   # the sides that end at their measured wrist
            for s, w in enumerate((J.R_WRIST, J.L_WRIST)):
                if not meas.hand_ends[s]:
                    fixed[w] = base[w] = meas.wrists[s]
    else:
        fixed[J.R_WRIST], fixed[J.L_WRIST] = meas.wrists[0], meas.wrists[1]
        base[[J.R_WRIST, J.L_WRIST]] = meas.wrists
    return fixed, base


def _chain_path(path: tuple[int, ...], meas: Measurement, hands: bool) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(the path the solver walks, the sides whose wrist the hands combine) of one chain path; with
    the hand segment the hands end the chain (``choose.hand_segment.hand_path``)."""
    if not hands:
        return path, ()
    return hand_path(path, meas.ray_d, meas.hand_ends)


def _occluded_candidates(meas: Measurement, params: CandidateParams, fixed: np.ndarray, base: np.ndarray,
                         hands: bool, L_prior: float | None) -> tuple[list, list, list, list, tuple[int, ...]]:
    """Candidates of an ``occluded-*`` or ``neck-only`` frame: the seen side closed at N (or L_prior),
    the hidden side(s) open from N. Sets N in ``fixed`` and ``base``. Returns (skeletons, L, residual m,
    labels, combined sides)."""
    joints, Ls, res, labels = [], [], [], []
    combined: tuple[int, ...] = ()
    mode = meas.mode
    fixed[J.NECK] = meas.neck
    base[J.NECK] = meas.neck
    seen_path = {"occluded-right": LEFT_FROM_NECK, "occluded-left": RIGHT_FROM_NECK}.get(mode)
    sides = []
    if seen_path is not None:
        path, combined = _chain_path(tuple(reversed(seen_path)), meas, hands)
        sides = _closed_chain(path, fixed, base, meas, params)  # wrist .. N
    elif L_prior is not None and np.isfinite(L_prior):
        sides = [(base.copy(), float(L_prior), 0.0, "")]
    hidden_paths = {"occluded-right": (RIGHT_FROM_NECK,), "occluded-left": (LEFT_FROM_NECK,),
                    "neck-only": (RIGHT_FROM_NECK, LEFT_FROM_NECK)}[mode]
    for sk, L, r, lab in sides:
        opens = []
        for hp in hidden_paths:
            p = _open_piece(hp, meas.neck, L, meas, params)
            if p is None:
                break
            opens.append(p)
        else:
            for combo in itertools.product(*[range(len(p.labels)) for p in opens]):
                s2 = sk.copy()
                labs = [lab] if lab else []
                for p, s in zip(opens, combo):
                    if p.joints:
                        s2[list(p.joints)] = p.points[s]
                    labs.append(p.labels[s])
                joints.append(s2)
                Ls.append(L)
                res.append(r)
                labels.append("|".join(labs))
    return joints, Ls, res, labels, combined


def _checked_candidates(meas: Measurement, params: CandidateParams, camera_forward: np.ndarray, joints: list,
                        Ls: list, res: list, labels: list, hands: bool, combined: tuple[int, ...]) -> FrameCandidates:
    """The frame's candidates from the solved skeletons: wrists placed from the hands (hand segment),
    N at the shoulders' midpoint, the plausibility checks. joints : K skeletons (7, 3) (or (9, 3))."""
    jts = np.array(joints)
    bend_ok, bend_why = np.ones(len(jts), bool), [()] * len(jts)
    if hands:
        jts = place_combined_wrists(jts, params.proportions, params.hand_cm, combined)
        bend_ok, bend_why = wrist_bend_check(jts)
        jts = jts[:, :7]
    both = np.all(np.isfinite(jts[:, [J.R_SHOULDER, J.L_SHOULDER]]), axis=(1, 2))
    mid = 0.5 * (jts[:, J.R_SHOULDER] + jts[:, J.L_SHOULDER])
    jts[:, J.NECK] = np.where(both[:, None], mid, jts[:, J.NECK])
    res_a = np.asarray(res, dtype=np.float64)
    ok, reasons = check_pose(jts, params.limits, camera_forward, residual=res_a, residual_tol_m=params.residual_tol_m)
    return FrameCandidates(meas.frame, jts, np.asarray(Ls, dtype=np.float64), res_a, np.asarray(ok, bool) & bend_ok,
                           tuple(labels), tuple(tuple(r) + b for r, b in zip(reasons, bend_why)), np.zeros(len(jts)),
                           meas.mode)


def build_candidates(meas: Measurement, params: CandidateParams, camera_forward: np.ndarray,
                     *, L_prior: float | None = None) -> FrameCandidates:
    """All candidate skeletons of one frame.

    camera_forward : (3,) primary camera's optical axis in the world (for the facing test).
    L_prior : the tracked body scale, needed when no closed chain fixes L (``neck-only``).
    """
    hands = meas.hands is not None    # the hand segment: the hands end the chain (choose.hand_segment)
    fixed, base = _chain_ends(meas)
    joints, Ls, res, labels = [], [], [], []
    mode = meas.mode
    combined: tuple[int, ...] = ()
    if mode == "chain4":
        path, combined = _chain_path(FULL_CHAIN, meas, hands)
        for sk, L, r, lab in _closed_chain(path, fixed, base, meas, params):
            joints.append(sk)
            Ls.append(L)
            res.append(r)
            labels.append(lab)
    elif mode in ("occluded-right", "occluded-left", "neck-only"):
        joints, Ls, res, labels, combined = _occluded_candidates(meas, params, fixed, base, hands, L_prior)
    elif mode == "triangulated":
        # no chain to close: the triangulated joints and the measured wrist, L not constrained
        cand = base.copy()
        tri = np.isfinite(fixed).all(axis=1)
        cand[tri] = fixed[tri]
        joints, Ls, res, labels = [cand], [np.nan], [0.0], ["T"]
    if not joints:
        return FrameCandidates.empty(meas.frame, mode)
    return _checked_candidates(meas, params, camera_forward, joints, Ls, res, labels, hands, combined)


def with_reprojection(cands: FrameCandidates, cameras: list[Camera], uv: np.ndarray) -> FrameCandidates:
    """``cands`` with ``reproj_px`` (K,), the RMS pixel error of each candidate in ``cameras`` against
    their observed pixels ``uv`` (C, 7, 2) over the joints seen (0 where none is)."""
    if len(cands.joints) == 0:
        return replace(cands, reproj_px=np.zeros(0))
    e = np.concatenate([np.linalg.norm(cam.project(cands.joints) - u[None], axis=-1)   # (K, 7) per camera
                        for cam, u in zip(cameras, uv)], axis=1)
    with np.errstate(invalid="ignore"):
        cnt = np.sum(np.isfinite(e), axis=1)
        return replace(cands, reproj_px=np.where(cnt > 0, np.sqrt(np.nansum(e**2, axis=1) / np.maximum(cnt, 1)), 0.0))


