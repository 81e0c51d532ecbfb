"""The figures (a) to (e) of one tracked recording, through the real pipeline (benchmarks/accuracy.py, semireal.py).

``evaluate(cfg)`` runs ``pipeline.run`` on a config with a reference and two views in
``cameras.views`` (primary, stereo) and reports the median elbow and shoulder error (mm) against
the reference of
  (a) smallest closing residual per frame (streaming candidates),
  (b) the online Kalman tracker,
  (c) the offline pass: Viterbi + RTS smoother + refinement (the pipeline's final output),
  (d) the best candidate per frame (oracle, among the candidates the offline pass chose from),
  (e) the two-view triangulation of the same joints that minimises the reprojection error in
      pixels (``tracker.geometry.triangulation.triangulate``),
  DLT: plain pixel DLT of the same joints (``triangulation.triangulate_dlt``),
plus the share of frames where (b) and (c) picked the oracle's candidate and the coverage of (b)
and (c) (the share of frames with a reference where all four joints have an estimate). It also
returns the pair's wrist-to-wrist keypoints (``uv_limbs``, not for the JSON), the input of
aniposelib's ``triangulate_optim`` (``bench_common.run_aniposelib``).
"""

from __future__ import annotations

import time

import numpy as np

from tracker.geometry.triangulation import triangulate, triangulate_dlt
from tracker.run import params, pipeline, summary

J = summary.ARM_JOINTS


def _oracle_index(cands, ref_t: np.ndarray) -> int:
    """Index of the candidate closest to the reference (median over the 4 arm joints), -1 if none."""
    if len(cands) == 0 or not np.all(np.isfinite(ref_t[J])):
        return -1
    e = np.nanmedian(np.linalg.norm(cands.joints[:, J] - ref_t[None, J], axis=-1), axis=1)
    return int(np.nanargmin(e)) if np.any(np.isfinite(e)) else -1


def _pick(cands_seq, idx) -> np.ndarray:
    out = np.full((len(cands_seq), 7, 3), np.nan)
    for t, (c, k) in enumerate(zip(cands_seq, idx)):
        if k >= 0:
            out[t] = c.joints[k]
    return out


def median_mm(est: np.ndarray, ref: np.ndarray) -> float:
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


def coverage(est: np.ndarray) -> float:
    return float(np.mean(np.all(np.isfinite(est[:, J]), axis=(1, 2))))


def streaming_candidates(result, cfg) -> list:
    """The streaming pass's candidates, recomputed (the pipeline keeps only the offline ones)."""
    from tracker.choose.candidates import build_candidates, with_reprojection

    cams = cfg.load_cameras()
    views = tuple(cfg.views) or tuple(cams)
    cparams = params.candidate_params(cfg)
    score_idx = params.scoring_views(cfg, views)
    score_cams = [cams[views[i]] for i in score_idx]
    fwd = cams[cfg.cameras.primary].forward
    L_prev = cparams.typical_L()
    out = []
    for t, m in enumerate(result.measurements):
        c = with_reprojection(build_candidates(m, cparams, fwd, L_prior=L_prev), score_cams, m.uv_px[score_idx])
        out.append(c)
        L = result.chosen["L"][t]
        if np.isfinite(L):
            L_prev = float(L)
    return out


def _online_index(cands_seq, online: np.ndarray, tol_m: float = 0.005) -> list[int]:
    """Index of the online choice (T, 7, 3) in the recomputed streaming candidates: the candidate
    whose arm joints lie within ``tol_m`` of it (the online tracker builds its own candidates after
    its warm-up, with a narrowed L range and N re-placed, so branch labels and L need not match)."""
    out = []
    for c, est in zip(cands_seq, online):
        k = -1
        if len(c) and np.all(np.isfinite(est[J])):
            d = np.max(np.linalg.norm(c.joints[:, J] - est[None, J], axis=-1), axis=1)
            if np.any(np.isfinite(d)) and np.nanmin(d) < tol_m:
                k = int(np.nanargmin(d))
        out.append(k)
    return out


def evaluate(cfg) -> dict:
    """All figures of one config (must have a reference and two views: primary, stereo), mm and shares."""
    t0 = time.perf_counter()
    off = pipeline.run(cfg, sink=None, offline=True, images=False)
    t1 = time.perf_counter()
    T = len(off.frames)
    ref = summary.load_reference(cfg, T)
    cams = cfg.load_cameras()
    views = tuple(cfg.views) or tuple(cams)
    ip, is_ = views.index(cfg.cameras.primary), views.index(cfg.cameras.stereo)
    stream = streaming_candidates(off, cfg)
    b_idx = _online_index(stream, off.online)
    # (a) smallest residual per frame, among the streaming candidates
    a_idx = [int(np.argmin(c.residual)) if len(c) else -1 for c in stream]
    # (d) oracle among the offline candidates; oracle of the streaming ones for (b)'s agreement
    d_idx = [_oracle_index(c, ref[t]) for t, c in enumerate(off.candidates)]
    d_on = [_oracle_index(c, ref[t]) for t, c in enumerate(stream)]
    # (e) the reprojection-minimising triangulation of the pair's raw keypoints; plain pixel DLT
    pair = [cams[cfg.cameras.primary], cams[cfg.cameras.stereo]]
    uv_pair = np.stack([np.stack([m.uv_px[ip, J], m.uv_px[is_, J]]) for m in off.measurements], axis=1)
    tri = np.full((T, 7, 3), np.nan)
    dlt = np.full((T, 7, 3), np.nan)
    tri[:, J] = triangulate(pair, uv_pair)        # (2, T, 4, 2) -> (T, 4, 3)
    dlt[:, J] = triangulate_dlt(pair, uv_pair)
    has_ref = np.all(np.isfinite(ref[:, J]), axis=(1, 2))

    def agree(idx, oracle) -> float:
        ok = [(i == o) for i, o in zip(idx, oracle) if o >= 0]
        return float(np.mean(ok)) if ok else float("nan")

    res = {
        "a_smallest_residual": median_mm(_pick(stream, a_idx), ref),
        "b_online": median_mm(off.online, ref),
        "c_offline_final": median_mm(off.final, ref),
        "c_offline_choice": median_mm(off.offline, ref) if off.offline is not None else float("nan"),
        # the final track on the frames the choice estimates (the others are the coverage fill's)
        "c_final_on_choice_frames": (median_mm(np.where(np.isfinite(off.offline), off.final, np.nan), ref)
                                     if off.offline is not None else float("nan")),
        "d_oracle": median_mm(_pick(off.candidates, d_idx), ref),
        "e_reproj": median_mm(tri, ref),
        "dlt": median_mm(dlt, ref),
        "b_picks_oracle": agree(b_idx, d_on),
        "c_picks_oracle": agree(list(off.offline_index), d_idx),
        "coverage_b": coverage(off.online[has_ref]),
        "coverage_c": coverage(off.final[has_ref]),
        "L": off.L,
        "proportions_cm": summary._props(off.proportions),
        "frames": T,
        "time_s": round(t1 - t0, 2),
    }
    res["c_over_e"] = res["c_offline_final"] / res["e_reproj"]
    res["c_over_dlt"] = res["c_offline_final"] / res["dlt"]
    res["b_over_c"] = res["b_online"] / res["c_offline_final"]
    # not for the JSON (bench_common.round_floats drops "_" keys): aniposelib's input and the reference
    res["_uv_limbs"] = np.stack([np.stack([m.uv_px[ip, :6], m.uv_px[is_, :6]]) for m in off.measurements], axis=1)
    res["_ref"] = ref
    res["_summary"] = off.summary
    return res


def add_optim(res: dict, optim: np.ndarray) -> None:
    """Add aniposelib's ``triangulate_optim`` (T, 6, 3) RWrist .. LWrist, world metres, to ``res``.

    ``optim``: its median elbow and shoulder error (mm) against ``res["_ref"]``;
    ``c_over_optim``: (c) divided by it.
    """
    est = np.full((optim.shape[0], 7, 3), np.nan)
    est[:, :6] = optim
    res["optim"] = median_mm(est, res["_ref"])
    res["c_over_optim"] = res["c_offline_final"] / res["optim"]
