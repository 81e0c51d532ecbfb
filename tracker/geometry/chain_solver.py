"""The end-determined articulated chain (Ren & Xu 2002, eq. 9): every root of every sign branch.

Owns the public API of the closed-form chain solve (:func:`solve_chain`, :func:`closing_residual`,
:func:`solve_open_chain`); pure (numpy + numba only: no cv2, filterpy, rerun, logging side
effects or IO). The method below lives in ``chain_inputs`` (validation, the ``ChainRoots``
result, branch labels, defaults), ``chain_grid`` (steps 1-3 and the frame drivers),
``chain_branch`` (steps 4-5 on one branch) and ``chain_walk`` (the chain walk at one L, domain
edges, Brent's root and minimum).

Model (world frame, metres)
---------------------------
Fixed ends ``P_A`` (start) and ``P_B`` (end); inner joints ``P_i = o_i + k_i d_i``
(i = 1..n), ``o_i`` the centre of the camera that sees joint i, ``d_i`` a unit direction.
Bones ``|P_{i-1} P_i| = L m_{i-1}`` (``P_0 = P_A``) and the closing bone
``|P_n P_B| = L m_n``. With ``w_i = o_i - P_{i-1}`` (offset from the previous joint to the
ray's own origin) each bone is a quadratic in ``k_i``::

    k_i = -(d_i . w_i) +/- sqrt(D_i),   D_i = (L m_{i-1})^2 - |w_i - (d_i . w_i) d_i|^2

(``+``: far root, ``-``: near root). Given L and one sign per joint, the k_i follow in turn:
2^n branches. A branch exists at L where every ``D_i >= 0`` and every ``k_i > 0`` (the joint
in front of its camera). The one unknown left is L, a root of the signed closing residual

    f(L) = |P_n(L) - P_B| - L m_n.

Search (per frame, per branch)
------------------------------
1. Evaluate the branch tree on a uniform grid of L over ``[L_min, L_max]``; the k_1 pair is
   shared by all branches, the k_2 quadruple by half of them, ... (2 + 4 + ... + 2^n nodes
   instead of n 2^n), each node written in its parent's k only, so the loops vectorise.
2. Where a joint appears or disappears between two grid points, locate the edge of its
   domain to machine precision (Illinois regula falsi on the domain margin
   ``min_i(D_i, k_i L m_{i-1})``, a continuous function that changes sign exactly there;
   one edge per node and grid step, shared by every branch below it) and add the edge,
   where the + and - branches of a vanishing square root meet, as a sample (f there is
   evaluated with that square root snapped to 0).
3. Islands: every branch below a node born inside a grid step is also tested at the node's
   edge; a branch that exists there but at neither grid point (near-tangent bones: the
   shoulder line of a subject facing the camera) gets its own short sample run.
4. Every sign change of f between consecutive samples is refined by Brent's method to
   machine precision (if f jumps instead, the branch has a gap inside the step: the step is
   rescanned on 32 sub-samples with their edges).
5. Every local minimum of ``|f|`` over the samples (without a sign change next to it) is
   refined by Brent's minimiser on ``sign(f) f``: if the minimum crosses zero, both roots
   are bracketed and refined; if it only touches zero (``|f| <= root_tol``, a double or
   near-double root, e.g. a tangency) the minimiser's point is reported as a root. The
   smallest ``|f|`` found on the branch's domain is reported as ``best_L, best_residual``.

Limits: a branch piece that is born and dies again inside one grid step without being alive
at its parent joint's edge, and pairs of roots closer than a grid step whose dip does not
show as a local minimum of the samples, can be missed. On random upper-limb poses this
loses the true pose in ~0.05-0.25 % of frames, all within ~1e-5 in L of a double tangency
(benchmarks/README.md). Roots within ~sqrt(eps) of a domain edge (where f has an infinite
slope) are located to ~1e-8 relative only. The default grid (64 points over 150-200 cm:
0.8 cm of height) only has to separate roots; they are refined exactly.

Why numba: each frame is 2^n branches x grid evaluations plus a few dozen scalar
refinements; vectorised numpy spends its time in temporaries and Python-level loops over the
refinements (see benchmarks/README.md, "## Solver"). The kernels are ``@njit(cache=True)``;
the batch kernel runs frames in parallel (``prange``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tracker.errors import InputError
from tracker.geometry.chain_open import open_chain
from tracker.geometry.chain_grid import _solve_parallel, _solve_serial
from tracker.geometry.chain_inputs import (
    DEFAULT_GRID,
    DEFAULT_ROOT_TOL_M,
    ChainRoots,
    branch_labels,
    validate_chain_inputs,
)

__all__ = [
    "closing_residual",
    "solve_chain",
    "solve_open_chain",
]

#: Frames per call from which the batch kernel runs frames in parallel.
_PARALLEL_MIN_FRAMES = 64
#: False in a forked child (``run.measure_worker.fork_child``): numba's OpenMP layer does not survive
#: a fork (the child would be terminated on its first parallel call), so the serial kernel runs there
PARALLEL_ALLOWED = True


# ----------------------------------------------------------------------------- public API
def solve_chain(end_a, end_b, origins, directions, bone_m, L_range, *, grid: int = DEFAULT_GRID,
                max_roots: int = 4, root_tol: float = DEFAULT_ROOT_TOL_M, allow_nan: bool = False,
                parallel: bool | None = None) -> ChainRoots:
    """All roots in L of every sign branch of an end-determined chain.

    Parameters
    ----------
    end_a, end_b : (..., 3) float, world metres: the fixed ends P_A and P_B.
    origins : (..., n, 3) float, world metres: origin of each inner joint's ray (its camera
        centre). Rays of one chain may come from different cameras.
    directions : (..., n, 3) float, unit ray directions, world frame.
    bone_m : (n + 1,) float, metres: bone lengths at L = 1, ``P_A P_1, ..., P_n P_B``.
    L_range : (L_min, L_max), ``0 < L_min < L_max``: the searched scale (height / 180 cm).
    grid : int >= 2, grid points bracketing roots (each root is then refined to machine
        precision; the grid only has to separate roots).
    max_roots : int >= 1, roots stored per branch (R).
    root_tol : metres; a local minimum of |f| at most this far from 0 counts as a double root.
    allow_nan : accept NaN inputs; frames with any NaN get no roots (else InputError).
    parallel : run frames on all cores (default: when there are >= 64 frames; never in a forked
        child, ``PARALLEL_ALLOWED``).

    Returns
    -------
    ChainRoots with leading dims ``...``; see its docstring.

    Raises
    ------
    InputError : bad shapes, NaN, non-unit or zero rays, non-positive proportions, empty or
        inverted L range, bad grid/max_roots.
    """
    A, Bp, O, D, m, rng = validate_chain_inputs(end_a, end_b, origins, directions, bone_m, L_range,
                                                allow_nan=allow_nan)
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 2:
        raise InputError(f"grid must be an integer >= 2, got {grid!r}", field="grid")
    if isinstance(max_roots, bool) or not isinstance(max_roots, (int, np.integer)) or max_roots < 1:
        raise InputError(f"max_roots must be an integer >= 1, got {max_roots!r}", field="max_roots")
    if not (isinstance(root_tol, (int, float)) and math.isfinite(root_tol) and root_tol >= 0):
        raise InputError(f"root_tol must be a finite number >= 0, got {root_tol!r}", field="root_tol")
    lead = A.shape[:-1]
    n = D.shape[-2]
    nb = 1 << n
    F = int(np.prod(lead)) if lead else 1
    R = int(max_roots)
    A2 = A.reshape(F, 3)
    B2 = Bp.reshape(F, 3)
    O2 = O.reshape(F, n, 3)
    D2 = D.reshape(F, n, 3)
    outL = np.full((F, nb, R), np.nan)
    outJ = np.full((F, nb, R, n, 3), np.nan)
    outR = np.full((F, nb, R), np.nan)
    outN = np.zeros((F, nb), dtype=np.int64)
    bestL = np.full((F, nb), np.nan)
    bestR = np.full((F, nb), np.inf)
    if parallel is None:
        parallel = F >= _PARALLEL_MIN_FRAMES
    if parallel and PARALLEL_ALLOWED:
        nchunks = min(F, 8 * numba.get_num_threads())
        _solve_parallel(A2, B2, O2, D2, m, rng[0], rng[1], int(grid), float(root_tol), nchunks,
                        outL, outJ, outR, outN, bestL, bestR)
    else:
        _solve_serial(A2, B2, O2, D2, m, rng[0], rng[1], int(grid), float(root_tol),
                      outL, outJ, outR, outN, bestL, bestR)
    return ChainRoots(
        branches=branch_labels(n),
        L=outL.reshape(lead + (nb, R)),
        joints=outJ.reshape(lead + (nb, R, n, 3)),
        residual=outR.reshape(lead + (nb, R)),
        n_roots=outN.reshape(lead + (nb,)),
        best_L=bestL.reshape(lead + (nb,)),
        best_residual=bestR.reshape(lead + (nb,)),
    )


def _signs_array(signs, n: int) -> np.ndarray:
    if isinstance(signs, str):
        if len(signs) != n or any(c not in "+-" for c in signs):
            raise InputError(f"signs must be {n} characters of '+'/'-', got {signs!r}", field="signs")
        return np.array([1.0 if c == "+" else -1.0 for c in signs])
    s = np.asarray(signs, dtype=np.float64)
    if s.shape != (n,) or not np.all(np.abs(s) == 1.0):
        raise InputError(f"signs must be ({n},) of +1/-1, got {s.tolist()}", field="signs")
    return s


def _chain_forward(A, O, D, m, L, s):
    """numpy: joints (..., n, 3) for scale L (...) and signs s; NaN where the branch is absent.

    s is (n,) (one branch) or (n, B) (every branch: s[i] broadcasts against L's last axis).
    Returns the joints and ``alive`` (...) bool, broadcast against the signs.
    """
    n = D.shape[-2]
    P = A
    out = []
    alive = np.ones(np.shape(L), dtype=bool)
    for i in range(n):
        w = O[..., i, :] - P
        dw = np.einsum("...j,...j->...", D[..., i, :], w)
        u = w - dw[..., None] * D[..., i, :]
        r = L * m[i]
        disc = r * r - np.einsum("...j,...j->...", u, u)
        k = -dw + s[i] * np.sqrt(np.maximum(disc, 0.0))
        alive = alive & (disc >= 0.0) & (k > 0.0)
        P = O[..., i, :] + k[..., None] * D[..., i, :]
        out.append(P)
    J = np.stack(out, axis=-2)
    return np.where(alive[..., None, None], J, np.nan), alive


def closing_residual(end_a, end_b, origins, directions, bone_m, L, signs) -> np.ndarray:
    """Signed closing residual f(L) = |P_n(L) - P_B| - L m_n of one sign branch (numpy).

    Parameters
    ----------
    end_a, end_b : (..., 3) world metres; origins, directions : (..., n, 3); bone_m : (n + 1,) m.
    L : scalar or array broadcasting against the leading dims ``...``.
    signs : str like ``"+-++"`` or (n,) of +1/-1 (+1 far root).

    Returns
    -------
    (...) float64 metres; NaN where the branch does not exist at L (a square-root argument
    < 0 or some k_i <= 0).
    """
    A, Bp, O, D, m, _ = validate_chain_inputs(end_a, end_b, origins, directions, bone_m, None)
    s = _signs_array(signs, D.shape[-2])
    L = np.asarray(L, dtype=np.float64)
    lead = np.broadcast_shapes(A.shape[:-1], L.shape)
    A = np.broadcast_to(A, lead + (3,))
    Bp = np.broadcast_to(Bp, lead + (3,))
    O = np.broadcast_to(O, lead + O.shape[-2:])
    D = np.broadcast_to(D, lead + D.shape[-2:])
    L = np.broadcast_to(L, lead)
    J, alive = _chain_forward(A, O, D, m, L, s)
    f = np.linalg.norm(J[..., -1, :] - Bp, axis=-1) - L * m[-1]
    return np.where(alive, f, np.nan)


def solve_open_chain(end_a, origins, directions, bone_m, L) -> tuple[np.ndarray, np.ndarray]:
    """Chain with one fixed end and L known (occlusion mode): every branch's joints.

    Parameters
    ----------
    end_a : (..., 3) world metres, the fixed end.
    origins, directions : (..., n, 3) world metres / unit vectors, the inner joints' rays.
    bone_m : (n,) or (n + 1,) metres at L = 1 (a last closing bone, if given, is ignored).
    L : scalar or (...) body scale, > 0.

    Returns
    -------
    joints : (..., B, n, 3) world metres, B = 2**n in ``branch_labels(n)`` order; NaN where the
        branch does not exist.
    valid : (..., B) bool.
    """
    A, _, O, D, m, _ = validate_chain_inputs(end_a, None, origins, directions, bone_m, None, n_bones="open")
    L = np.asarray(L, dtype=np.float64)
    if not np.all(np.isfinite(L)) or np.any(L <= 0):
        raise InputError(f"L must be finite and > 0, got {L.tolist()}", field="L")
    n = D.shape[-2]
    if A.ndim == 1 and L.ndim == 0:   # one frame: the kernel (the same bits, without numpy's overheads)
        return open_chain(A, O, D, m, float(L))
    lead = np.broadcast_shapes(A.shape[:-1], L.shape)
    signs = np.array([[1.0 if c == "+" else -1.0 for c in lab] for lab in branch_labels(n)])  # (B, n)
    A = np.broadcast_to(A, lead + (3,))[..., None, :]
    O = np.broadcast_to(O, lead + (n, 3))[..., None, :, :]
    D = np.broadcast_to(D, lead + (n, 3))[..., None, :, :]
    L = np.broadcast_to(L, lead)[..., None]
    return _chain_forward(A, O, D, m, L, signs.T)
