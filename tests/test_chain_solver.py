"""Tests of tracker.geometry.chain_solver: paper case, reference agreement, properties, degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.chain_inputs import ChainRoots, branch_labels, validate_chain_inputs
from tracker.geometry.chain_solver import closing_residual, solve_chain, solve_open_chain
from tracker.geometry.skeleton import Proportions

# Table 1 of PAPER.md, centimetres
P_TRUE_CM = np.array([
    [0.0000, -20.0000, 600.0000],
    [10.6163, -6.6217, 621.5219],
    [22.0245, -0.3894, 654.9588],
    [68.2245, -0.3894, 654.9588],
    [92.6618, -17.1078, 675.2153],
    [103.2781, -30.4861, 696.7372],
])
PX = np.array([[203.2393, 151.0104], [214.1267, 144.3912], [260.5413, 144.3912], [282.2992, 160.6717]])
L_PAPER = (150 / 180, 200 / 180)


def _paper_inputs():
    cam = Camera.from_paper(658.0, 192.0, 144.0)
    o, d = cam.rays(PX)
    return P_TRUE_CM[0] / 100, P_TRUE_CM[5] / 100, o, d, Proportions().chain_m()


def _assert_padding(r: ChainRoots) -> None:
    """Finite values exactly where a root is stored, NaN padding elsewhere."""
    R = r.L.shape[-1]
    stored = np.arange(R) < r.n_roots[..., None]
    assert np.all(np.isfinite(r.L[stored])) and np.all(np.isnan(r.L[~stored]))
    assert np.all(np.isfinite(r.residual[stored])) and np.all(np.isnan(r.residual[~stored]))
    assert np.all(np.isfinite(r.joints[stored])) and np.all(np.isnan(r.joints[~stored]))
    exists = np.isfinite(r.best_L)
    assert np.all(np.isfinite(r.best_residual[exists])) and np.all(np.isinf(r.best_residual[~exists]))
    assert np.all(exists[r.n_roots > 0])


# ----------------------------------------------------------------------------- paper case
def test_paper_table1_single_root_and_accuracy():
    A, B, o, d, m = _paper_inputs()
    r = solve_chain(A, B, o, d, m, L_PAPER)
    assert r.branches == branch_labels(4) and len(r.branches) == 16
    assert r.L.shape == (16, 4) and r.joints.shape == (16, 4, 4, 3) and r.n_roots.shape == (16,)
    _assert_padding(r)
    assert int(r.n_roots.sum()) == 1  # in 150..200 cm only the true branch closes
    b = r.branches.index("++++")
    assert r.n_roots[b] == 1
    assert abs(r.L[b, 0] - 175 / 180) < 1e-4
    err_cm = np.linalg.norm(r.joints[b, 0] * 100 - P_TRUE_CM[1:5], axis=1)
    assert err_cm.mean() < 0.002
    assert r.residual[b, 0] < 1e-12
    # the joints satisfy every bone equation exactly at the root
    chain = np.vstack([A, r.joints[b, 0], B])
    bones = np.linalg.norm(np.diff(chain, axis=0), axis=1)
    np.testing.assert_allclose(bones, r.L[b, 0] * m, rtol=1e-12)
    # and the closing residual of that branch vanishes there
    assert abs(closing_residual(A, B, o, d, m, r.L[b, 0], "++++")) < 1e-12


def test_broadcast_and_batch_agree_with_single_frames():
    A, B, o, d, m = _paper_inputs()
    rng = np.random.default_rng(1)
    cam = Camera.from_paper(658.0, 192.0, 144.0)
    px = PX + rng.normal(0, 1.5, (70, 4, 2))
    O, D = cam.rays(px)
    rb = solve_chain(A, B, O, D, m, L_PAPER)  # 70 frames: parallel kernel
    rs = solve_chain(A, B, O, D, m, L_PAPER, parallel=False)
    assert rb.L.shape == (70, 16, 4) and rb.joints.shape == (70, 16, 4, 4, 3)
    np.testing.assert_array_equal(rb.n_roots, rs.n_roots)
    np.testing.assert_array_equal(rb.L, rs.L)
    for t in (0, 33, 69):
        r1 = solve_chain(A, B, O[t], D[t], m, L_PAPER)
        np.testing.assert_array_equal(r1.L, rb.L[t])
        np.testing.assert_array_equal(r1.best_residual, rb.best_residual[t])
    _assert_padding(rb)
    ro = solve_chain(np.broadcast_to(A, (70, 3)), B, O, D, m, L_PAPER)  # read-only views are fine
    np.testing.assert_array_equal(ro.L, rb.L)
    r_ro = solve_chain(np.broadcast_to(A, (70, 3))[3], B, O[3], D[3], m, L_PAPER)
    np.testing.assert_array_equal(r_ro.L, rb.L[3])
    grid2 = solve_chain(A, B, O.reshape(7, 10, 4, 3), D.reshape(7, 10, 4, 3), m, L_PAPER)
    assert grid2.L.shape == (7, 10, 16, 4)
    np.testing.assert_array_equal(grid2.L.reshape(70, 16, 4), rb.L)


# ----------------------------------------------------------------------------- reference
def _ref_f(A, B, O, D, m, L, signs):
    """Slow scalar closing residual (plain paper formula with ray origins), None if absent."""
    P = [float(v) for v in A]
    for i, s in enumerate(signs):
        w = [O[i][q] - P[q] for q in range(3)]
        dw = sum(D[i][q] * w[q] for q in range(3))
        ww = sum(w[q] * w[q] for q in range(3))
        disc = dw * dw - ww + (L * m[i]) ** 2
        if disc < 0:
            return None
        k = -dw + (1.0 if s == "+" else -1.0) * math.sqrt(disc)
        if k <= 0:
            return None
        P = [O[i][q] + k * D[i][q] for q in range(3)]
    return math.dist(P, B) - L * m[-1]


def _ref_roots(A, B, O, D, m, L_range, samples=3000):
    """Reference: dense scalar scan + bisection of every sign change, per branch."""
    out = {}
    n = len(D)
    Ls = np.linspace(L_range[0], L_range[1], samples)
    for lab in branch_labels(n):
        roots = []
        prev = None
        for L in Ls:
            f = _ref_f(A, B, O, D, m, L, lab)
            if f is not None and prev is not None and prev[1] is not None and (f > 0) != (prev[1] > 0):
                a, fa, b = prev[0], prev[1], L
                for _ in range(200):
                    c = 0.5 * (a + b)
                    if c in (a, b):
                        break
                    fc = _ref_f(A, B, O, D, m, c, lab)
                    if fc is None:
                        break
                    if (fc > 0) == (fa > 0):
                        a, fa = c, fc
                    else:
                        b = c
                roots.append(0.5 * (a + b))
            prev = (L, f)
        out[lab] = roots
    return out


def _random_chain(rng, n, two_views):
    """A random chain in front of one or two cameras, with exact rays (world = first camera)."""
    C = [np.zeros(3), np.array([1.2, 0.1, 0.3])]
    P = [np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(3.0, 5.0)])]
    for _ in range(n + 1):
        step = rng.normal(size=3)
        step /= np.linalg.norm(step)
        P.append(P[-1] + rng.uniform(0.25, 0.45) * step)
    P = np.array(P)
    view = rng.integers(0, 2 if two_views else 1, n)
    O = np.array([C[v] for v in view])
    D = P[1:-1] - O
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    L_true = rng.uniform(0.9, 1.05)
    m = np.linalg.norm(np.diff(P, axis=0), axis=1) / L_true
    return P, O, D, m, L_true


@pytest.mark.parametrize("seed", range(8))
def test_matches_scalar_reference(seed):
    rng = np.random.default_rng(100 + seed)
    n = 1 + seed % 4
    P, O, D, m, L_true = _random_chain(rng, n, two_views=seed % 2 == 1)
    rng_L = (0.8, 1.2)
    r = solve_chain(P[0], P[-1], O, D, m, rng_L, grid=64, max_roots=8)
    ref = _ref_roots(P[0], P[-1], O, D, m, rng_L, samples=2000 if n < 4 else 800)
    _assert_padding(r)
    for b, lab in enumerate(r.branches):
        fast = sorted(r.L[b, : r.n_roots[b]])
        # every sign change the reference brackets is a root of the fast solver, to ~1e-12
        for x in ref[lab]:
            assert fast, (lab, x)
            assert min(abs(np.array(fast) - x)) < 1e-12 * max(1.0, x), (lab, x, fast)
        # and every fast root is a genuine root of the reference residual
        for x in fast:
            f = _ref_f(P[0], P[-1], O, D, m, x, lab)
            assert f is not None and abs(f) < 1e-9, (lab, x, f)


# ----------------------------------------------------------------------------- properties
@st.composite
def chains(draw):
    n = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    two = draw(st.booleans())
    return n, seed, two


def _look_at(C, target):
    z = target - C
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(-up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(chains())
def test_true_pose_among_solutions(case):
    """Random plausible limb poses (bones 25-45 cm, bending < 150 deg) before random cameras."""
    n, seed, two = case
    rng = np.random.default_rng(seed)
    start = rng.uniform(-0.5, 0.5, 3) + np.array([0.0, 0.0, 1.3])  # world Z up, metres
    pts = [start]
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    for _ in range(n + 1):
        # each bone turns by at most ~150 deg from the previous one (no folding back)
        turn = rng.normal(size=3) * 0.9
        direction = direction + turn
        direction /= np.linalg.norm(direction)
        pts.append(pts[-1] + rng.uniform(0.25, 0.45) * direction)
    P = np.array(pts)
    centre = P.mean(axis=0)
    cams = []
    for _ in range(2 if two else 1):
        az = rng.uniform(0, 2 * np.pi)
        dist = rng.uniform(2.5, 6.0)
        C = centre + dist * np.array([np.cos(az), np.sin(az), 0.0]) + np.array([0, 0, rng.uniform(-0.3, 0.5)])
        R = _look_at(C, centre)
        K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
        cams.append(Camera("c", K, np.zeros(5), R, -R @ C, (640, 480)))
    view = rng.integers(0, len(cams), n)
    O = np.empty((n, 3))
    D = np.empty((n, 3))
    for i in range(n):
        o, d = cams[view[i]].rays(cams[view[i]].project(P[i + 1]))
        O[i], D[i] = o, d
    L_true = rng.uniform(0.85, 1.1)
    m = np.linalg.norm(np.diff(P, axis=0), axis=1) / L_true
    r = solve_chain(P[0], P[-1], O, D, m, (150 / 180, 200 / 180), max_roots=6)
    _assert_padding(r)
    scale = np.linalg.norm(P - centre, axis=1).max() + 6.0
    found = False
    for b in range(len(r.branches)):
        for j in range(r.n_roots[b]):
            if abs(r.L[b, j] - L_true) <= 1e-6 * L_true and np.abs(r.joints[b, j] - P[1:-1]).max() <= 1e-6 * scale:
                found = True
    assert found, (n, seed, two, L_true)


def test_open_chain_recovers_true_pose():
    rng = np.random.default_rng(5)
    P, O, D, m, L_true = _random_chain(rng, 3, two_views=True)
    J, valid = solve_open_chain(P[0], O, D, m[:3], L_true)
    assert J.shape == (8, 3, 3) and valid.shape == (8,)
    assert np.all(np.isnan(J[~valid])) and np.all(np.isfinite(J[valid]))
    err = np.abs(J[valid] - P[1:-1]).max(axis=(1, 2))
    assert err.min() < 1e-12
    J2, v2 = solve_open_chain(np.stack([P[0]] * 2), np.stack([O] * 2), np.stack([D] * 2), m, np.array([L_true, L_true]))
    assert J2.shape == (2, 8, 3, 3)
    np.testing.assert_array_equal(v2[0], valid)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 5), st.integers(0, 2**32 - 1), st.floats(0.3, 3.0))
def test_open_chain_kernel_matches_numpy_bit_for_bit(n, seed, L_scale):
    """The one-frame kernel behind solve_open_chain gives the numpy broadcast path's bits, dead
    branches (NaN rows, valid False) included."""
    from tracker.geometry.chain_open import open_chain
    from tracker.geometry.chain_solver import _chain_forward

    rng = np.random.default_rng(seed)
    P, O, D, m, L_true = _random_chain(rng, n, two_views=bool(seed % 2))
    L = L_true * L_scale
    J, valid = open_chain(P[0], O, D, m, L)
    signs = np.array([[1.0 if c == "+" else -1.0 for c in lab] for lab in branch_labels(n)])
    J_np, v_np = _chain_forward(P[0][None, :], O[None], D[None], m, np.array([L]), signs.T)
    assert J.shape == (2 ** n, n, 3) and valid.dtype == bool
    np.testing.assert_array_equal(valid, v_np)
    assert np.array_equal(J, J_np, equal_nan=True)
    # the public entry point takes the kernel for one frame and the broadcast path for a batch
    J1, v1 = solve_open_chain(P[0], O, D, m, L)
    J2, v2 = solve_open_chain(P[0][None], O[None], D[None], m, np.array([L]))
    assert np.array_equal(J1, J2[0], equal_nan=True) and np.array_equal(v1, v2[0])


# ----------------------------------------------------------------------------- degenerate cases
def _ray(C, P):
    d = P - C
    return d / np.linalg.norm(d)


def test_tangency_root_at_domain_edge():
    """Bone perpendicular to the ray at the true pose: the root sits where + and - meet."""
    C = np.zeros(3)
    A = np.array([0.1, 0.0, 4.0])
    # P1 on the Thales sphere over [A, C]: (P1 - A) . (P1 - C) = 0
    u = np.array([0.0, 1.0, 0.0])
    mid, rad = 0.5 * (A + C), 0.5 * np.linalg.norm(A - C)
    v = A - mid
    v /= np.linalg.norm(v)
    ang = 0.08
    P1 = mid + rad * (np.cos(ang) * v + np.sin(ang) * u)
    assert abs(np.dot(P1 - A, P1 - C)) < 1e-12
    B = P1 + np.array([0.3, -0.1, 0.1])
    L_true = 1.0
    m = np.array([np.linalg.norm(P1 - A), np.linalg.norm(B - P1)])
    r = solve_chain(A, B, C[None], _ray(C, P1)[None], m, (0.9, 1.1))
    _assert_padding(r)
    hits = [(b, j) for b in range(2) for j in range(r.n_roots[b]) if abs(r.L[b, j] - L_true) < 1e-7]
    assert hits, (r.L, r.best_L, r.best_residual)
    b, j = hits[0]
    assert np.linalg.norm(r.joints[b, j, 0] - P1) < 1e-6
    assert r.residual[b, j] <= 1e-9


def test_double_root_touching_zero_is_reported():
    """f(L) touches zero (f = f' = 0) without a sign change: found by the minimum search."""
    C = np.zeros(3)
    A = np.array([0.0, 0.0, 4.0])
    d = _ray(C, np.array([0.25, 0.1, 3.8]))
    m0, m1, L0 = 0.4, 0.2, 1.0

    def p1(L):  # the '+' branch joint
        w = C - A
        dw = d @ w
        disc = dw * dw - w @ w + (L * m0) ** 2
        return C + (-dw + math.sqrt(disc)) * d

    h = 1e-6
    t = (p1(L0 + h) - p1(L0 - h)) / (2 * h)  # dP1/dL
    tn = t / np.linalg.norm(t)
    perp = np.cross(tn, [0.3, 1.0, 0.2])
    perp /= np.linalg.norm(perp)
    a = -m1 / np.linalg.norm(t)  # u . t = -m1 makes f'(L0) = 0
    u = a * tn + math.sqrt(1 - a * a) * perp
    B = p1(L0) + L0 * m1 * u
    r = solve_chain(A, B, C[None], d[None], np.array([m0, m1]), (0.8, 1.2), root_tol=1e-9)
    _assert_padding(r)
    b = r.branches.index("+")
    assert r.n_roots[b] >= 1
    j = int(np.argmin(np.abs(r.L[b, : r.n_roots[b]] - L0)))
    assert abs(r.L[b, j] - L0) < 1e-4  # a double root is only defined to ~sqrt(eps) of f
    assert r.residual[b, j] <= 1e-9
    # pull B slightly towards the curve: two roots closer together than a grid step, both found
    B2 = p1(L0) + (L0 * m1 - 2e-6) * u
    r2 = solve_chain(A, B2, C[None], d[None], np.array([m0, m1]), (0.8, 1.2))
    near = np.sort(r2.L[b, : r2.n_roots[b]])
    near = near[np.abs(near - L0) < 0.01]
    assert len(near) == 2 and near[1] - near[0] < (0.4 / 63)
    for x in near:
        assert abs(closing_residual(A, B2, C[None], d[None], np.array([m0, m1]), x, "+")) < 1e-12


def test_bone_along_the_ray():
    """The previous joint lies on the ray (bone seen end-on): both roots exist, the true one found."""
    C = np.zeros(3)
    A = np.array([0.05, 0.02, 4.0])
    d = _ray(C, A)
    P1 = A - 0.3 * d  # towards the camera, on the same ray
    B = P1 + np.array([0.25, 0.05, -0.1])
    m = np.array([0.3, np.linalg.norm(B - P1)])
    r = solve_chain(A, B, C[None], d[None], m, (0.7, 1.3))
    _assert_padding(r)
    b = r.branches.index("-")
    assert np.any(np.abs(r.L[b, : r.n_roots[b]] - 1.0) < 1e-10)


def test_end_at_camera_centre():
    """A fixed end at the ray's origin: only the far root exists (k- = -L m < 0)."""
    C = np.zeros(3)
    P1 = np.array([0.1, 0.2, 0.35])
    B = P1 + np.array([0.2, 0.0, 0.1])
    m = np.array([np.linalg.norm(P1), np.linalg.norm(B - P1)])
    r = solve_chain(C, B, C[None], _ray(C, P1)[None], m, (0.8, 1.2))
    _assert_padding(r)
    assert r.n_roots[r.branches.index("-")] == 0
    assert not np.isfinite(r.best_L[r.branches.index("-")])
    bp = r.branches.index("+")
    assert np.any(np.abs(r.L[bp, : r.n_roots[bp]] - 1.0) < 1e-10)


def test_joint_behind_camera_gives_explicit_no_root():
    C = np.zeros(3)
    A = np.array([0.1, 0.0, 0.2])
    P1 = np.array([0.15, 0.05, -0.15])  # behind the camera (z < 0)
    B = np.array([0.2, 0.3, 0.1])
    m = np.array([np.linalg.norm(P1 - A), np.linalg.norm(B - P1)])
    d = _ray(C, np.array([0.15, 0.05, 0.15]))  # the camera can only see the mirror direction
    r = solve_chain(A, B, C[None], d[None], m, (0.95, 1.05))
    _assert_padding(r)
    for b in range(2):
        for j in range(r.n_roots[b]):
            assert r.joints[b, j, 0, 2] > 0  # any root found is in front of the camera
    assert not np.any(np.abs(r.L[np.isfinite(r.L)] - 1.0) < 1e-9)


def test_L_range_near_zero_no_branch_exists():
    A, B, o, d, m = _paper_inputs()
    r = solve_chain(A, B, o, d, m, (1e-9, 2e-9))
    _assert_padding(r)
    assert r.n_roots.sum() == 0
    assert np.all(np.isnan(r.best_L)) and np.all(np.isinf(r.best_residual))


def test_nan_frames_allowed_give_no_roots():
    A, B, o, d, m = _paper_inputs()
    O = np.stack([o, o])
    D = np.stack([d, d])
    D[1, 2] = np.nan
    r = solve_chain(A, B, O, D, m, L_PAPER, allow_nan=True)
    assert r.n_roots[0].sum() == 1 and r.n_roots[1].sum() == 0
    _assert_padding(r)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("mutate, field, text", [
    (lambda a: a.update(directions=a["directions"] * 1.01), "directions", "unit"),
    (lambda a: a["directions"].__setitem__((1,), 0.0), "directions", "zero length"),
    (lambda a: a.update(bone_m=-a["bone_m"]), "bone_m", "positive"),
    (lambda a: a["bone_m"].__setitem__(2, np.nan), "bone_m", "finite"),
    (lambda a: a.update(L_range=(1.1, 0.9)), "L_range", "0 < L_min < L_max"),
    (lambda a: a.update(L_range=(1.0, 1.0)), "L_range", "0 < L_min < L_max"),
    (lambda a: a.update(L_range=(-0.1, 1.0)), "L_range", "0 < L_min < L_max"),
    (lambda a: a["end_a"].__setitem__(0, np.nan), "end_a", "NaN"),
    (lambda a: a["origins"].__setitem__((0, 1), np.inf), "origins", "infinite"),
    (lambda a: a.update(end_b=np.zeros(2)), "end_b", "shape"),
    (lambda a: a.update(bone_m=a["bone_m"][:4]), "bone_m", "shape (5,)"),
    (lambda a: a.update(origins=a["origins"][:3]), "origins", "3 joints"),
])
def test_bad_inputs_raise_input_error(mutate, field, text):
    A, B, o, d, m = _paper_inputs()
    args = dict(end_a=A.copy(), end_b=B.copy(), origins=o.copy(), directions=d.copy(), bone_m=m.copy(),
                L_range=L_PAPER)
    mutate(args)
    with pytest.raises(InputError) as exc:
        solve_chain(args["end_a"], args["end_b"], args["origins"], args["directions"], args["bone_m"], args["L_range"])
    assert exc.value.field == field
    assert text in str(exc.value)
    assert "\n" not in str(exc.value)


def test_bad_grid_and_roots():
    A, B, o, d, m = _paper_inputs()
    with pytest.raises(InputError, match="grid"):
        solve_chain(A, B, o, d, m, L_PAPER, grid=1)
    with pytest.raises(InputError, match="max_roots"):
        solve_chain(A, B, o, d, m, L_PAPER, max_roots=0)
    out = validate_chain_inputs(A, B, o, d, m, L_PAPER)
    assert out[0].flags.c_contiguous and out[5] == L_PAPER


# ----------------------------------------------------------------------------- random degenerate configurations
@st.composite
def degenerate_chains(draw):
    """A random 1..4-joint chain with one degeneracy forced on it: a fixed end at a camera centre,
    two joints on parallel rays from two cameras, a bone seen end-on, a joint behind the camera,
    or a height range squeezed towards zero."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(1, 4))
    kind = draw(st.sampled_from(["end-at-centre", "parallel-rays", "end-on", "behind", "tiny-L"]))
    pts = np.cumsum(np.vstack([[rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(2.0, 4.0)],
                               rng.normal(0.0, 0.2, (n + 1, 3))]), axis=0)
    C = np.zeros((n, 3))
    if kind == "parallel-rays" and n >= 2:
        C[1] = [0.12, 0.0, 0.0]
        pts[2] = pts[1] + C[1]  # joint 2's ray from camera 2 is parallel to joint 1's from camera 1
    if kind == "end-on" and n >= 1:
        pts[1] = pts[0] * (1.0 - 0.3 / np.linalg.norm(pts[0]))  # bone 0 along joint 1's ray
    if kind == "behind":
        pts[1, 2] = -abs(pts[1, 2])
    m = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    A, B = pts[0].copy(), pts[-1].copy()
    if kind == "end-at-centre":
        A = C[0].copy()
    inner = pts[1:-1]
    d = inner - C
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "behind":
        d[0] = -d[0]  # the camera sees the mirror of a point behind it
    L_range = (1e-6, 2e-6) if kind == "tiny-L" else (0.8, 1.25)
    return kind, A, B, C, d, m, L_range


@settings(max_examples=150, deadline=None)
@given(degenerate_chains())
def test_degenerate_configurations_never_leak_nan(case):
    """Either roots (finite, with tiny residuals and the right bone lengths) or an explicit no-root
    result (NaN padding, best_residual inf where the branch never exists): no NaN elsewhere."""
    kind, A, B, C, d, m, L_range = case
    r = solve_chain(A, B, C, d, m, L_range)
    _assert_padding(r)
    for b in range(len(r.branches)):
        for k in range(int(r.n_roots[b])):
            L, P = r.L[b, k], r.joints[b, k]
            chain = np.vstack([A, P, B])
            bones = np.linalg.norm(np.diff(chain, axis=0), axis=1)
            assert np.allclose(bones[:-1], L * m[:-1], rtol=1e-6, atol=1e-9), kind
            assert abs(bones[-1] - L * m[-1]) == pytest.approx(r.residual[b, k], abs=1e-9)
            assert r.residual[b, k] < 1e-6, kind
    if kind == "tiny-L":
        assert r.n_roots.sum() == 0


def test_zero_or_negative_proportions_are_refused():
    A, B, o, d, m = _paper_inputs()
    for bad in (0.0, -0.1):
        mm = m.copy()
        mm[2] = bad
        with pytest.raises(InputError, match="bone"):
            solve_chain(A, B, o, d, mm, L_PAPER)


def test_root_bracket_across_a_gap():
    """A counterexample hypothesis found (parallel rays): a sign change whose bracket holds a
    domain gap; Brent converged on the jump and reported L = 1.00051 with a 3.6 mm residual as a
    root. The bracket is now scanned instead, which finds the real root at L = 1.00621."""
    A = np.array([0.1534833009780222, 0.1326877928892412, 2.6147583431470087])
    B = np.array([-0.12712007178114865, 0.7807105981253035, 1.7652082609491213])
    C = np.array([[0.0, 0, 0], [0.12, 0, 0], [0, 0, 0], [0, 0, 0]])
    d = np.array([[-0.0044467841130305, -0.07652232722054766, 0.997057951950539],
                  [-0.0044467841130305, -0.07652232722054766, 0.997057951950539],
                  [-0.09204134836716707, 0.09717285012192493, 0.9910024356125143],
                  [-0.24812769819497962, 0.22959111839684138, 0.9411272834966312]])
    m = np.array([0.5282676782219683, 0.12, 0.5021620755874044, 0.4719483221765285, 0.595052324903018])
    r = solve_chain(A, B, C, d, m, (0.8, 1.25))
    b = r.branches.index("--++")
    n = int(r.n_roots[b])
    assert n == 2
    assert np.all(r.residual[b, :n] < 1e-9)
    assert r.L[b, :n] == pytest.approx([1.0, 1.0062076450793298], abs=1e-9)
    assert sum(int(k) for k in r.n_roots) == 8
