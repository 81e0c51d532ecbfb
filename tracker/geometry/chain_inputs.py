"""Inputs and results of the end-determined chain solver: validation, ``ChainRoots``, branch labels, defaults.

Pure (numpy + numba only: no cv2, filterpy, rerun, logging side effects or IO). The model and the
search are described in :mod:`tracker.geometry.chain_solver`; this module owns what crosses its
public API:

- the inputs (world frame, metres): fixed ends ``end_a`` / ``end_b`` (..., 3), ray origins
  (camera centres) ``origins`` (..., n, 3), unit ray directions ``directions`` (..., n, 3),
  bone lengths at L = 1 ``bone_m`` (n + 1,); the scale L is dimensionless (height / 180 cm).
  :func:`validate_chain_inputs` checks them and returns float64 C-contiguous arrays broadcast
  to common leading (frame) dims, raising :class:`~tracker.errors.InputError` naming the field;
- the result :class:`ChainRoots` (every root of every sign branch, NaN-padded) and the branch
  order :func:`branch_labels` (``itertools.product("+-", repeat=n)``: branch 0 is all far roots);
- the defaults: grid points, double-root tolerance, unit-direction tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import product

import numpy as np
from numba import njit

from tracker.errors import InputError

__all__ = [
    "ChainRoots",
    "branch_labels",
    "validate_chain_inputs",
    "DEFAULT_GRID",
    "DEFAULT_ROOT_TOL_M",
]

#: Grid points over [L_min, L_max] used to bracket roots (they are then refined exactly).
DEFAULT_GRID = 64
#: A local minimum of |f| at most this far from zero (metres) counts as a (double) root.
DEFAULT_ROOT_TOL_M = 1e-9
#: Tolerance on |d| - 1 for a direction to count as unit.
UNIT_TOL = 1e-6


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class ChainRoots:
    """Every root of every sign branch of an end-determined chain.

    Leading dimensions ``...`` are the frames of the input; B = 2**n branches, R = max_roots.

    Attributes
    ----------
    branches : (B,) str labels; character i is the sign of inner joint i ("+" far, "-" near),
        in ``itertools.product("+-", repeat=n)`` order (branch 0 is all "+").
    L : (..., B, R) float64, roots in L (dimensionless, height / 180 cm), increasing,
        NaN-padded after ``n_roots``.
    joints : (..., B, R, n, 3) float64, world metres, the inner joints at each root; NaN-padded.
    residual : (..., B, R) float64, metres, ``|f(L)|`` at each root (~1e-15 for a simple root,
        up to ``root_tol`` for a double root); NaN-padded.
    n_roots : (..., B) int64, roots stored for the branch (at most R; extra roots, in
        increasing L, are dropped).
    best_L : (..., B) float64, L of the smallest ``|f|`` on the branch's domain within the
        range (a root if there is one); NaN if the branch never exists in the range.
    best_residual : (..., B) float64, metres, that smallest ``|f|``; inf if the branch never
        exists in the range.
    """

    branches: tuple[str, ...]
    L: np.ndarray
    joints: np.ndarray
    residual: np.ndarray
    n_roots: np.ndarray
    best_L: np.ndarray
    best_residual: np.ndarray

    @property
    def n_inner(self) -> int:
        """n, the number of inner joints."""
        return int(self.joints.shape[-2])

    def total_roots(self) -> np.ndarray:
        """(...) int, roots over all branches."""
        return self.n_roots.sum(axis=-1)


@lru_cache(maxsize=32)
def branch_labels(n: int) -> tuple[str, ...]:
    """(2**n,) branch labels in the solver's order: ``branch_labels(2) == ("++", "+-", "-+", "--")``."""
    return tuple("".join(p) for p in product("+-", repeat=n))


# ----------------------------------------------------------------------------- validation
_FIELDS = ("", "end_a", "end_b", "origins", "directions", "directions", "directions", "bone_m", "bone_m")


@njit(cache=True)
def _check_numeric(A, Bf, O, D, m, allow_nan, unit_tol):
    """Flat float64 arrays -> (code, value); code 0 = fine (see validate_chain_inputs)."""
    for v in A:
        if math.isinf(v) or (not allow_nan and v != v):
            return 1, v
    for v in Bf:
        if math.isinf(v) or (not allow_nan and v != v):
            return 2, v
    for v in O:
        if math.isinf(v) or (not allow_nan and v != v):
            return 3, v
    for j in range(D.shape[0] // 3):
        x = D[3 * j]
        y = D[3 * j + 1]
        z = D[3 * j + 2]
        if math.isinf(x) or math.isinf(y) or math.isinf(z):
            return 4, x
        nrm = math.sqrt(x * x + y * y + z * z)
        if nrm != nrm:
            if not allow_nan:
                return 4, nrm
            continue
        if nrm < 1e-12:
            return 5, nrm
        if abs(nrm - 1.0) > unit_tol:
            return 6, nrm
    for v in m:
        if not math.isfinite(v):
            return 7, v
        if v <= 0.0:
            return 8, v
    return 0, 0.0


def _as_f64(name: str, value) -> np.ndarray:
    """float64, C-contiguous and writeable (read-only views would compile other kernels)."""
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("must be an array of numbers", field=name) from None
    return arr if arr.flags.writeable else arr.copy()


def _check_ray_shapes(end_a, origins, directions):
    """end_a (..., 3), origins (..., n, 3) world metres, directions (..., n, 3) -> float64 A, O, D, n.

    Checks shapes only (values come later); n, the number of inner joints, is 1 to 16.
    """
    A = _as_f64("end_a", end_a)
    O = _as_f64("origins", origins)
    D = _as_f64("directions", directions)
    if A.ndim < 1 or A.shape[-1] != 3:
        raise InputError(f"must have shape (..., 3), got {A.shape}", field="end_a")
    if O.ndim < 2 or O.shape[-1] != 3:
        raise InputError(f"must have shape (..., n, 3), got {O.shape}", field="origins")
    if D.ndim < 2 or D.shape[-1] != 3:
        raise InputError(f"must have shape (..., n, 3), got {D.shape}", field="directions")
    n = D.shape[-2]
    if n < 1:
        raise InputError("must hold at least one inner joint (n >= 1)", field="directions")
    if n > 16:
        raise InputError(f"at most 16 inner joints are supported (2**n branches), got {n}", field="directions")
    if O.shape[-2] != n:
        raise InputError(f"has {O.shape[-2]} joints but directions has {n}", field="origins")
    return A, O, D, n


def _check_end_b(end_b):
    """end_b (..., 3) world metres -> float64, or None for an open chain."""
    if end_b is None:
        return None
    B_ = _as_f64("end_b", end_b)
    if B_.ndim < 1 or B_.shape[-1] != 3:
        raise InputError(f"must have shape (..., 3), got {B_.shape}", field="end_b")
    return B_


def _check_bone_shape(bone_m, n: int, n_bones: str) -> np.ndarray:
    """bone_m -> float64 (n + 1,) metres at L = 1, or (n,) too when ``n_bones == "open"``."""
    m = _as_f64("bone_m", bone_m)
    if m.ndim != 1 or not (m.shape[0] == n + 1 or (n_bones == "open" and m.shape[0] == n)):
        expect = f"({n + 1},)" if n_bones == "closed" else f"({n},) or ({n + 1},)"
        raise InputError(f"must have shape {expect} for n = {n} inner joints, got {m.shape}", field="bone_m")
    return m


def _raise_numeric(code: int, val: float, m: np.ndarray):
    """Raise the InputError for a non-zero ``_check_numeric`` code (val: the offending value or norm)."""
    field = _FIELDS[code]
    if code <= 4:
        raise InputError(f"contains {'infinite' if math.isinf(val) else 'NaN'} values", field=field)
    if code == 5:
        raise InputError("a ray direction has zero length", field=field)
    if code == 6:
        raise InputError(f"must be unit vectors (found a norm of {val:.6g})", field=field)
    if code == 7:
        raise InputError(f"bone proportions must be finite, got {m.tolist()}", field=field)
    raise InputError(f"bone proportions must be positive, got {m.tolist()}", field=field)


def _check_L_range(L_range):
    """(L_min, L_max), dimensionless, ``0 < L_min < L_max`` and finite -> (float, float); None passes."""
    if L_range is None:
        return None
    try:
        lo, hi = (float(v) for v in L_range)
    except (TypeError, ValueError):
        raise InputError(f"must be two numbers (L_min, L_max), got {L_range!r}", field="L_range") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"must be finite, got ({lo}, {hi})", field="L_range")
    if not (0.0 < lo < hi):
        raise InputError(f"must satisfy 0 < L_min < L_max (empty or inverted), got ({lo}, {hi})",
                         field="L_range")
    return (lo, hi)


def _broadcast_frames(A, B_, O, D, n: int):
    """Broadcast A, B_ (..., 3) and O, D (..., n, 3) to common leading (frame) dims ``...``.

    Returned as they are when the leading dims already agree, else as float64 C-contiguous copies;
    B_ may be None.
    """
    lead = A.shape[:-1]
    same = O.shape[:-2] == lead and D.shape[:-2] == lead and (B_ is None or B_.shape[:-1] == lead)
    if same:
        return A, B_, O, D
    shapes = [A.shape[:-1], O.shape[:-2], D.shape[:-2]] + ([B_.shape[:-1]] if B_ is not None else [])
    try:
        lead = np.broadcast_shapes(*shapes)
    except ValueError:
        raise InputError(f"leading (frame) dimensions do not broadcast: {shapes}", field="end_a") from None
    A = np.broadcast_to(A, lead + (3,))
    O = np.broadcast_to(O, lead + (n, 3))
    D = np.broadcast_to(D, lead + (n, 3))
    if B_ is not None:
        B_ = np.broadcast_to(B_, lead + (3,))
    A, O, D = (_as_f64(k, v) for k, v in (("end_a", A), ("origins", O), ("directions", D)))
    if B_ is not None:
        B_ = _as_f64("end_b", B_)
    return A, B_, O, D


def validate_chain_inputs(end_a, end_b, origins, directions, bone_m, L_range=None, *,
                          allow_nan: bool = False, n_bones: str = "closed"):
    """Check and normalise the solver's inputs; raise :class:`InputError` naming the field.

    Parameters
    ----------
    end_a : (..., 3) world metres, the fixed start P_A.
    end_b : (..., 3) world metres, the fixed end P_B, or None (open chain).
    origins : (..., n, 3) world metres, ray origins (camera centres).
    directions : (..., n, 3) unit ray directions, world frame (``| |d| - 1 | <= 1e-6``).
    bone_m : (n + 1,) (closed) or (n,) / (n + 1,) (open) bone lengths at L = 1, metres, > 0.
    L_range : (L_min, L_max) with ``0 < L_min < L_max``, finite; or None (not checked).
    allow_nan : if True, NaN in the per-frame arrays is accepted (such frames get no roots).
    n_bones : "closed" (bone_m must be (n + 1,)) or "open" ((n,) or (n + 1,)).

    Returns
    -------
    end_a, end_b, origins, directions : float64 C-contiguous, broadcast to common leading
        dims ``(..., 3)`` and ``(..., n, 3)`` (end_b None if given None).
    bone_m : (n + 1,) or (n,) float64.
    L_range : (float, float) or None.

    Raises
    ------
    InputError : wrong shapes, NaN or infinite values, zero or non-unit directions,
        non-positive or NaN proportions, empty or inverted L range.
    """
    A, O, D, n = _check_ray_shapes(end_a, origins, directions)
    B_ = _check_end_b(end_b)
    m = _check_bone_shape(bone_m, n, n_bones)
    flat_b = B_.reshape(-1) if B_ is not None else A.reshape(-1)
    code, val = _check_numeric(A.reshape(-1), flat_b, O.reshape(-1), D.reshape(-1), m, bool(allow_nan), UNIT_TOL)
    if code:
        _raise_numeric(code, val, m)
    rng = _check_L_range(L_range)
    A, B_, O, D = _broadcast_frames(A, B_, O, D, n)
    return A, B_, O, D, m, rng
