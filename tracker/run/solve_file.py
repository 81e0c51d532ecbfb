"""``tracker solve FILE [--json]``: solve one end-determined chain described in a TOML/JSON file.

The file is read and validated by ``tracker.io.chain_file.load_problem`` (its docstring gives
the format; ``configs/paper-table1.toml`` is a worked example); this module solves the
problem and reports every root.

Output: a table like the paper's Table 2, or with ``--json`` exactly
``{"branches_examined": B, "solutions": [{"branch", "L", "height_cm", "residual",
"plausible", "reasons", "joints": {NAME: [x, y, z]}}]}`` listing every root (plausible or
not), joints and residual in the file's units. Errors: ConfigError / InputError naming the
file and the field (the CLI prints one line and exits with 1).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.chain_inputs import ChainRoots
from tracker.geometry.chain_solver import solve_chain
from tracker.geometry.plausibility import check_pose
from tracker.geometry.skeleton import JOINT_NAMES, REFERENCE_HEIGHT_CM
from tracker.io.chain_file import ChainProblem, load_problem

__all__ = ["Solution", "solve_problem", "command"]


@dataclass(frozen=True, eq=False)
class Solution:
    """One root: branch label, L, residual (m), inner joints (n, 3) m, plausibility."""

    branch: str
    L: float
    residual_m: float
    joints: np.ndarray
    plausible: bool
    reasons: tuple[str, ...]


# ----------------------------------------------------------------------------- solving
def _skeletons(problem: ChainProblem, inner_joints: np.ndarray) -> np.ndarray:
    """(K, n, 3) inner joints -> (K, 7, 3) skeletons (ends added, Neck = mid-shoulders if unknown)."""
    K = inner_joints.shape[0]
    S = np.full((K, 7, 3), np.nan)
    idx = [JOINT_NAMES.index(j) for j in problem.chain]
    S[:, idx[0]] = problem.ends[0]
    S[:, idx[-1]] = problem.ends[1]
    S[:, idx[1:-1]] = inner_joints
    if "Neck" not in problem.chain:
        S[:, 6] = 0.5 * (S[:, 2] + S[:, 3])
    return S


def solve_problem(problem: ChainProblem) -> tuple[ChainRoots, list[Solution]]:
    """Every root of every branch, with the plausibility verdict (primary camera's axis)."""
    try:
        roots = solve_chain(problem.ends[0], problem.ends[1], problem.origins, problem.directions, problem.bone_m,
                            problem.height.L_range, grid=problem.grid, max_roots=problem.max_roots)
    except InputError as exc:
        raise InputError(str(exc), path=problem.path) from None
    found = [(b, j) for b in range(len(roots.branches)) for j in range(int(roots.n_roots[b]))]
    if not found:
        return roots, []
    inner = np.array([roots.joints[b, j] for b, j in found])
    res = np.array([roots.residual[b, j] for b, j in found])
    ok, why = check_pose(_skeletons(problem, inner), problem.limits, problem.cameras[problem.primary].forward,
                         residual=res, residual_tol_m=problem.residual_tol_m)
    sols = [Solution(roots.branches[b], float(roots.L[b, j]), float(res[k]), inner[k], bool(ok[k]), why[k])
            for k, (b, j) in enumerate(found)]
    return roots, sols


def to_json(problem: ChainProblem, roots: ChainRoots, sols: list[Solution]) -> dict:
    """The ``--json`` document (lengths in the file's units)."""
    u = problem.unit_m
    inner = problem.chain[1:-1]
    return {
        "branches_examined": len(roots.branches),
        "solutions": [
            {"branch": s.branch, "L": s.L, "height_cm": s.L * REFERENCE_HEIGHT_CM, "residual": s.residual_m / u,
             "plausible": s.plausible, "reasons": list(s.reasons),
             "joints": {name: [float(v) for v in s.joints[i] / u] for i, name in enumerate(inner)}}
            for s in sols
        ],
    }


def _primary_label(name: str) -> str:
    """"primary camera NAME", but not "primary camera camera" for a lone ``[camera]`` left unnamed."""
    return "primary camera" if name.strip().lower() == "camera" else f"primary camera {name!r}"


def format_table(problem: ChainProblem, roots: ChainRoots, sols: list[Solution], elapsed_s: float) -> str:
    """Readable report in the spirit of the paper's Table 2."""
    u, un = problem.unit_m, problem.unit_name
    lo, hi = problem.height.min_cm, problem.height.max_cm
    Lr = problem.height.L_range
    n_ok = sum(s.plausible for s in sols)
    lines = [
        f"chain {' - '.join(problem.chain)}  ({_primary_label(problem.primary)})",
        f"height {lo:g}-{hi:g} cm (L {Lr[0]:.4f}-{Lr[1]:.4f}), grid {problem.grid}, roots refined to machine precision",
        f"{len(roots.branches)} branches examined, {len(sols)} root(s), {n_ok} plausible, "
        f"{elapsed_s * 1e3:.2f} ms (solve + plausibility)",
        "",
        f"{'branch':<8} {'L':>9} {'height cm':>10} {'residual ' + un:>13}  verdict",
    ]
    for s in sols:
        verdict = "plausible" if s.plausible else "rejected: " + "; ".join(s.reasons)
        lines.append(f"{s.branch:<8} {s.L:>9.6f} {s.L * REFERENCE_HEIGHT_CM:>10.4f} {s.residual_m / u:>13.3g}  {verdict}")
    for k, s in enumerate(sols):
        lines += ["", f"solution {k + 1} (branch {s.branch}), joints in {un}:",
                  f"  {'joint':<10} {'X':>11} {'Y':>11} {'Z':>11}" + (f" {'|err| ' + un:>12}" if problem.truth is not None else "")]
        for i, name in enumerate(problem.chain[1:-1]):
            p = s.joints[i] / u
            row = f"  {name:<10} {p[0]:>11.4f} {p[1]:>11.4f} {p[2]:>11.4f}"
            if problem.truth is not None:
                row += f" {np.linalg.norm(s.joints[i] - problem.truth[i]) / u:>12.5f}"
            lines.append(row)
        if problem.truth is not None:
            err = np.linalg.norm(s.joints - problem.truth, axis=1) / u
            lines.append(f"  mean error to the truth: {np.nanmean(err):.5f} {un}")
    if not sols:
        best = int(np.argmin(roots.best_residual))
        lines.append(f"no root; closest branch {roots.branches[best]} at L = {roots.best_L[best]:.6f}, "
                     f"residual {roots.best_residual[best] / u:.4g} {un}")
    return "\n".join(lines)


def command(args) -> int:
    """CLI entry: ``args.file``, ``args.json``."""
    problem = load_problem(args.file)
    roots, sols = solve_problem(problem)  # the first call also loads the compiled solver
    t0 = time.perf_counter()
    solve_problem(problem)
    elapsed = time.perf_counter() - t0
    if getattr(args, "json", False):
        print(json.dumps(to_json(problem, roots, sols)))
    else:
        print(format_table(problem, roots, sols, elapsed))
    return 0
