"""Benchmark of the temporal choice, refinement and proportion search (synthetic data).

Prints one JSON line: per-frame times of the online tracker, the offline Viterbi, the
least-squares refinement and the chain solver (the baseline, same run), the proportion
search time, and the median inner-joint error of the offline choice vs the per-frame
smallest-residual plausible candidate and the per-frame oracle on real solver output.
Run: .venv/bin/python benchmarks/temporal.py
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_proportions import chain_inputs, person  # noqa: E402
from test_refine import CAMS, frame  # noqa: E402
from test_temporal import _synth_candidates, chosen_joints  # noqa: E402

from tracker.choose.kalman import TrackingParams  # noqa: E402
from tracker.choose.online import track_online  # noqa: E402
from tracker.choose.proportions import estimate_proportions_from_chains  # noqa: E402
from tracker.choose.refine import depth_arrays, refine_frames  # noqa: E402
from tracker.choose.viterbi import choose_offline  # noqa: E402
from tracker.geometry.chain_solver import solve_chain  # noqa: E402
from tracker.geometry.skeleton import Proportions  # noqa: E402


def main() -> None:
    out = {}
    errs = {"offline": [], "per_frame_residual": [], "oracle": [], "online": []}
    t_on = t_off = 0.0
    n_frames = 0
    for seed in (1, 2, 3, 4):
        seq, cands = _synth_candidates(seed, frames=90)
        truth = seq.joints
        cam = seq.cameras[0]
        p = TrackingParams(fps=30.0, pixel_noise_px=0.5, focal_px=float(cam.K[0, 0]), depth_m=2.5, chain_gain=4.0,
                           L_std=0.01)
        t0 = time.perf_counter()
        on = track_online(cands, p)
        t1 = time.perf_counter()
        off = choose_offline(cands, p)
        t2 = time.perf_counter()
        t_on += t1 - t0
        t_off += t2 - t1
        n_frames += len(cands)

        def med(J):
            return float(np.nanmedian(np.linalg.norm(J[:, 1:5] - truth[:, 1:5], axis=-1)) * 1e3)
        per = np.array([int(np.argmin(c.residual + 1e3 * ~c.plausible)) if len(c) else -1 for c in cands])
        orc = np.array([int(np.nanargmin(np.nanmean(np.linalg.norm(c.joints[:, 1:5] - truth[t, 1:5], axis=-1), axis=1)))
                        if len(c) else -1 for t, c in enumerate(cands)])
        errs["offline"].append(med(chosen_joints(cands, off)[0]))
        errs["online"].append(med(np.stack([c.joints for c in on])))
        errs["per_frame_residual"].append(med(chosen_joints(cands, per)[0]))
        errs["oracle"].append(med(chosen_joints(cands, orc)[0]))
    out["median_inner_joint_err_mm_by_seed"] = {k: [round(v, 1) for v in vals] for k, vals in errs.items()}
    out["online_ms_per_frame"] = t_on / n_frames * 1e3
    out["offline_ms_per_frame"] = t_off / n_frames * 1e3

    # baseline: the chain solver on the same kind of frames, one call per frame
    sk = person(200, seed=3)
    inputs = chain_inputs(sk, 0.001, 0.003, seed=4)
    t0 = time.perf_counter()
    for a, b, o, d in inputs:
        solve_chain(a, b, o, d, Proportions().chain_m(), (0.7, 1.3))
    solver_ms = (time.perf_counter() - t0) / len(inputs) * 1e3
    out["solver_ms_per_frame_baseline"] = solver_ms

    rng = np.random.default_rng(0)
    bl = Proportions().chain_m() * 0.95
    n = 100
    frames = [frame(rng, CAMS) for _ in range(n)]
    prior = np.stack([f[0] + rng.normal(0, 0.03, (7, 3)) for f in frames])
    z, zs = depth_arrays([[(0, CAMS[0], CAMS[0].depth(f[0][0]), 0.02)] for f in frames], CAMS[0])
    t0 = time.perf_counter()   # the product's way: every frame in one banded solve (choose.refine.refine_frames)
    refine_frames(np.stack([f[2] for f in frames]), CAMS, np.stack([f[1] for f in frames]), 2.0, bl, 0.01, CAMS[0],
                  z, zs, prior, np.tile(np.eye(3) * 0.03 ** 2, (7, 1, 1)))
    out["refine_ms_per_frame"] = (time.perf_counter() - t0) / n * 1e3
    t0 = time.perf_counter()
    estimate_proportions_from_chains(solve_chain, chain_inputs(person(90, seed=3), 0.001, 0.003, 4), max_frames=60,
                                     L_rel_std=0.008)
    out["proportions_chains_s_60_frames"] = time.perf_counter() - t0
    for k in ("online_ms_per_frame", "offline_ms_per_frame", "refine_ms_per_frame"):
        out[k.replace("_ms_per_frame", "_vs_solver")] = out[k] / solver_ms
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    main()
