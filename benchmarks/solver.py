"""Chain-solver benchmark: single frames, a 10,000-frame batch, and scipy least_squares.

    .venv/bin/python benchmarks/solver.py [--frames 10000] [--scipy-frames 40] [--seed 0]

Generates upper-limb chains (n = 4, the paper's proportions, heights 150-200 cm) seen by
one camera at 2.5-6 m, with exact rays, so the true pose is a root. Times on the same
chains: (a) ``solve_chain`` one frame per call, (b) one call on the whole batch, (c) what a
user would write instead: ``scipy.optimize.least_squares`` on the unknowns (k_1..k_n, L)
with the n + 1 bone equations as residuals, started from 16 initial guesses (one per sign
branch at the mid-range L), on a subset. Also (d) the grid stage alone in vectorised numpy
(no refinement), to show why the solver is compiled. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from itertools import product
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.geometry.chain_solver import solve_chain  # noqa: E402
from tracker.geometry.skeleton import Proportions  # noqa: E402

L_RANGE = (150 / 180, 200 / 180)


def make_chains(rng: np.random.Generator, F: int):
    """F upper-limb poses in the camera frame (camera at the origin, +z forward, y down)."""
    m = Proportions().chain_m()
    L = rng.uniform(*L_RANGE, F)
    yaw = rng.uniform(-0.5, 0.5, F)
    centre = np.stack([rng.uniform(-0.4, 0.4, F), rng.uniform(-0.2, 0.2, F), rng.uniform(2.5, 6.0, F)], axis=1)
    s = np.stack([np.cos(yaw), np.zeros(F), np.sin(yaw)], axis=1)  # right -> left shoulder
    front = np.stack([np.sin(yaw), np.zeros(F), -np.cos(yaw)], axis=1)  # towards the camera
    down = np.array([0.0, 1.0, 0.0])
    half = 0.5 * L[:, None] * m[2]
    rs, ls = centre - half * s, centre + half * s

    def arm(shoulder, outward):
        a = rng.uniform(0.1, 1.3, F)[:, None]  # abduction from hanging
        f = rng.uniform(-0.6, 1.2, F)[:, None]  # forward flexion
        u = np.cos(a) * down + np.sin(a) * outward
        u = np.cos(f) * u + np.sin(f) * front
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        elbow = shoulder + L[:, None] * m[1] * u
        bend = rng.uniform(0.2, 2.0, F)[:, None]
        v = np.cross(u, outward)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        fa = np.cos(bend) * u + np.sin(bend) * np.where((v @ front[0] < 0)[:, None], -v, v)
        fa /= np.linalg.norm(fa, axis=1, keepdims=True)
        return elbow, elbow + L[:, None] * m[0] * fa

    re, rw = arm(rs, -s)
    le, lw = arm(ls, s)
    inner = np.stack([re, rs, ls, le], axis=1)  # (F, 4, 3)
    D = inner / np.linalg.norm(inner, axis=2, keepdims=True)
    O = np.zeros_like(D)
    return rw, lw, O, D, m, L, inner


def scipy_solve(A, B, O, D, m, L_range):
    """16 least_squares starts; returns a list of (L, joints (n, 3)) that converged (cost ~ 0)."""
    n = len(D)
    L0 = 0.5 * (L_range[0] + L_range[1])
    sols = []

    def fun(x):
        k, L = x[:n], x[n]
        P = np.vstack([A, O + k[:, None] * D, B])
        return np.linalg.norm(np.diff(P, axis=0), axis=1) - L * m

    for signs in product((1.0, -1.0), repeat=n):
        k0 = np.empty(n)
        prev = A
        for i in range(n):  # each start: the chain of one sign branch at L0
            w = O[i] - prev
            dw = D[i] @ w
            disc = max((L0 * m[i]) ** 2 - (w @ w - dw * dw), 0.0)
            k0[i] = max(-dw + signs[i] * np.sqrt(disc), 1e-3)
            prev = O[i] + k0[i] * D[i]
        lo = np.r_[np.full(n, 1e-6), L_range[0]]
        hi = np.r_[np.full(n, np.inf), L_range[1]]
        r = least_squares(fun, np.r_[k0, L0], bounds=(lo, hi))
        if r.cost < 1e-16:
            sols.append((r.x[n], O + r.x[:n, None] * D))
    return sols


def numpy_grid_only(A, B, O, D, m, L_range, G=64):
    """The grid stage only (no edges, no refinement), vectorised over frames x branches x grid."""
    F, n = D.shape[:2]
    Ls = np.linspace(*L_range, G)
    signs = np.array(list(product((1.0, -1.0), repeat=n)))  # (B, n)
    P = np.broadcast_to(A[:, None, None, :], (F, len(signs), G, 3))
    alive = np.ones((F, len(signs), G), bool)
    for i in range(n):
        w = O[:, None, None, i] - P
        d = D[:, None, None, i]
        dw = np.einsum("fbgj,fbgj->fbg", np.broadcast_to(d, w.shape), w)
        u = w - dw[..., None] * d
        disc = (Ls * m[i]) ** 2 - np.einsum("fbgj,fbgj->fbg", u, u)
        k = -dw + signs[None, :, i, None] * np.sqrt(np.maximum(disc, 0.0))
        alive &= (disc >= 0) & (k > 0)
        P = O[:, None, None, i] + k[..., None] * d
    f = np.linalg.norm(P - B[:, None, None, :], axis=-1) - Ls * m[n]
    f = np.where(alive, f, np.nan)
    return np.sum(np.diff(np.sign(f), axis=-1) != 0, axis=-1)


def first_call_seconds() -> float:
    code = ("import time; t0 = time.perf_counter(); import numpy as np; "
            "from tracker.geometry.chain_solver import solve_chain; "
            "solve_chain(np.zeros(3), np.array([0.5, 0, 3.0]), np.zeros((4, 3)), "
            "np.tile([0.0, 0.0, 1.0], (4, 1)), np.full(5, 0.3), (0.8, 1.1)); "
            "print(time.perf_counter() - t0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    return float(out.stdout.strip().splitlines()[-1])


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--single-frames", type=int, default=500)
    ap.add_argument("--scipy-frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    A, B, O, D, m, L_true, inner = make_chains(rng, a.frames)
    solve_chain(A[:100], B[:100], O[:100], D[:100], m, L_RANGE)  # load the compiled kernels
    solve_chain(A[0], B[0], O[0], D[0], m, L_RANGE)

    def recall(r, idx):
        hits = 0
        for t in idx:
            ok = np.abs(r.L[t] - L_true[t]) <= 1e-6 * L_true[t]
            ok &= np.abs(r.joints[t] - inner[t]).max(axis=(-1, -2)) <= 1e-6 * 6.0
            hits += bool(ok.any())
        return hits / len(idx)

    # (a) one frame per call
    S = min(a.single_frames, a.frames)
    t0 = time.perf_counter()
    singles = [solve_chain(A[t], B[t], O[t], D[t], m, L_RANGE) for t in range(S)]
    us_single = (time.perf_counter() - t0) / S * 1e6
    single_recall = np.mean([
        any(abs(r.L[b, j] - L_true[t]) <= 1e-6 * L_true[t] and np.abs(r.joints[b, j] - inner[t]).max() <= 6e-6
            for b in range(16) for j in range(r.n_roots[b]))
        for t, r in enumerate(singles)])
    # (b) the batch, best of 3
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        rb = solve_chain(A, B, O, D, m, L_RANGE)
        times.append(time.perf_counter() - t0)
    fps = a.frames / min(times)
    t0 = time.perf_counter()
    solve_chain(A, B, O, D, m, L_RANGE, parallel=False)
    fps_serial = a.frames / (time.perf_counter() - t0)
    batch_recall = recall(rb, range(a.frames))
    # (c) scipy on a subset
    K = min(a.scipy_frames, a.frames)
    t0 = time.perf_counter()
    sp = [scipy_solve(A[t], B[t], O[t], D[t], m, L_RANGE) for t in range(K)]
    ms_scipy = (time.perf_counter() - t0) / K * 1e3
    sp_true = np.mean([any(abs(L - L_true[t]) <= 1e-6 * L_true[t] and np.abs(J - inner[t]).max() <= 6e-6
                           for L, J in s) for t, s in enumerate(sp)])
    # all roots of the exact solver on the subset, and how many scipy's 16 starts reach
    total = found = 0
    for t in range(K):
        for b in range(16):
            for j in range(rb.n_roots[t, b]):
                total += 1
                found += any(abs(L - rb.L[t, b, j]) <= 1e-6 and np.abs(J - rb.joints[t, b, j]).max() <= 1e-5
                             for L, J in sp[t])
    # the paper's own chain (Table 1), its pixels jittered by 2 px: 10,000 frames
    from tracker.geometry.camera import Camera

    cam = Camera.from_paper(658.0, 192.0, 144.0)
    px = np.array([[203.2393, 151.0104], [214.1267, 144.3912], [260.5413, 144.3912], [282.2992, 160.6717]])
    Op, Dp = cam.rays(px + rng.normal(0.0, 2.0, (a.frames, 4, 2)))
    Ap = np.broadcast_to(np.array([0.0, -0.2, 6.0]), (a.frames, 3))
    Bp = np.broadcast_to(np.array([1.032781, -0.304861, 6.967372]), (a.frames, 3))
    t0 = time.perf_counter()
    for t in range(S):
        solve_chain(Ap[t], Bp[t], Op[t], Dp[t], m, L_RANGE)
    us_single_paper = (time.perf_counter() - t0) / S * 1e6
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        solve_chain(Ap, Bp, Op, Dp, m, L_RANGE)
        times.append(time.perf_counter() - t0)
    fps_paper = a.frames / min(times)
    # (d) numpy grid stage alone, on 1000 frames
    M = min(1000, a.frames)
    t0 = time.perf_counter()
    numpy_grid_only(A[:M], B[:M], O[:M], D[:M], m, L_RANGE)
    numpy_fps = M / (time.perf_counter() - t0)
    out = {
        "benchmark": "chain_solver",
        "date": time.strftime("%Y-%m-%d"),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "frames": a.frames,
        "us_per_frame_single": round(us_single, 2),
        "frames_per_s_batch": round(fps),
        "frames_per_s_batch_one_core": round(fps_serial),
        "scipy_ms_per_frame": round(ms_scipy, 3),
        "speedup_vs_scipy": round(ms_scipy * 1e3 / us_single, 1),
        "speedup_vs_scipy_batch": round(ms_scipy * 1e-3 * fps, 1),
        "recall_true_single": round(float(single_recall), 4),
        "recall_true_batch": round(float(batch_recall), 4),
        "recall_true_scipy": round(float(sp_true), 4),
        "roots_per_frame": round(float(rb.n_roots.sum() / a.frames), 3),
        "scipy_recall_all_roots": round(found / max(total, 1), 4),
        "paper_chain_us_per_frame_single": round(us_single_paper, 2),
        "paper_chain_frames_per_s_batch": round(fps_paper),
        "numpy_grid_only_frames_per_s": round(numpy_fps),
        "first_call_fresh_process_s": round(first_call_seconds(), 3),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
