"""The solve and track stages of the streaming pass on the demo recording: CPU time per frame, and
a replay that checks another checkout gives the same candidates and choices.

    # main-thread CPU ms per frame of the pieces (a streaming run with images), and the wall stages
    .venv/bin/python benchmarks/solve_track.py --recording /tmp/pipe_rec stages
    # capture every build_candidates call and online step of that run (with one checkout) ...
    .venv/bin/python benchmarks/solve_track.py --recording /tmp/pipe_rec capture /tmp/st.pkl
    # ... then replay them (with this or another checkout): same outputs? CPU ms per call
    .venv/bin/python benchmarks/solve_track.py replay /tmp/st.pkl

Run it with ``PYTHONPATH`` on another checkout (e.g. ``git archive REV | tar -x -C DIR``) to time
that code; alternate the two on a shared machine. CPU time (``time.thread_time`` of the main thread,
``time.process_time`` in the replay) varies less than wall time when other processes share the cores.
The recording is the one ``benchmarks/pipeline.py --recording DIR`` writes (written here if missing).
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np

import tracker.choose.online as online
import tracker.run.params as run_params
import tracker.run.stream as stream
from tracker.choose.candidates import build_candidates
from tracker.io.config import load_config
from tracker.run.pipeline import run_to_files


def _recording(path: str | None, frames: int):
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    rec_dir = Path(path) if path else Path(tempfile.mkdtemp(prefix="tracker-bench-")) / "rec"
    cfg_path = rec_dir / "recording.toml"
    if not cfg_path.exists():   # the same recording as benchmarks/pipeline.py
        seq = make_sequence(RigSpec(), MotionSpec(frames=frames, hidden_hand=(frames // 2, frames // 2 + 30)),
                            pixel_noise_px=0.5, seed=7)
        cfg_path = write_recording(seq, rec_dir, images=True, name="bench")
    return load_config(cfg_path)


def _wrap(obj, name: str, label: str, acc: collections.Counter, hook=None) -> None:
    f = getattr(obj, name)

    def timed(*a, **k):
        t = time.thread_time()
        r = f(*a, **k)
        acc[label] += time.thread_time() - t
        if hook is not None:
            hook(a, k, r)
        return r

    setattr(obj, name, timed)


def stages(cfg, capture: str | None = None) -> dict:
    """Main-thread CPU ms per frame of build_candidates, the solve stage, the online step (and the
    wall stage times) over a streaming run with images; optionally capture the calls."""
    acc: collections.Counter = collections.Counter()
    calls, steps, state = [], [], {}

    def keep_bc(a, k, r):
        calls.append((a[0], a[1], a[2], k.get("L_prior"), r))

    def keep_step(a, k, r):
        cands, extra, update = (list(a[1:]) + [None, None])[:3]
        steps.append((cands, extra, None if update is None else update._meas, r))

    _wrap(run_params, "build_candidates", "build_candidates", acc, keep_bc if capture else None)
    _wrap(run_params, "with_reprojection", "with_reprojection", acc)
    _wrap(stream.StreamPass, "_candidates", "solve", acc)
    frames = [0]
    step_frame = stream.StreamPass.step

    def count(self, *a, **k):
        frames[0] += 1
        return step_frame(self, *a, **k)

    stream.StreamPass.step = count
    if capture:
        step0 = online.OnlineTracker.step

        def first_state(self, cands, extra_unary=None, update=None):
            if not state:
                state["tracker"] = copy.deepcopy(self)
                state["update"] = copy.deepcopy(update._u) if update is not None else None
            return step0(self, cands, extra_unary, update)

        online.OnlineTracker.step = first_state
    _wrap(online.OnlineTracker, "step", "online_step", acc, keep_step if capture else None)
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    run_to_files(cfg, out=tmp / "warm.rrd", exports=[], offline=False, images=False, progress=False)
    acc.clear()
    frames[0] = 0
    calls.clear()
    steps.clear()
    state.clear()
    res = run_to_files(cfg, out=tmp / "a.rrd", exports=[], offline=False, images=True, progress=False)
    nf = frames[0]
    out = {f"{k}_cpu_ms_per_frame": round(1e3 * v / nf, 3) for k, v in sorted(acc.items())}
    out["wall_ms_per_frame"] = {k: round(1e3 * v / nf, 2) for k, v in res.timings_s.items()}
    if capture:
        with open(capture, "wb") as fh:
            pickle.dump({"bc": calls, "steps": steps, "state": state}, fh)
        out["captured"] = {"build_candidates": len(calls), "online_steps": len(steps)}
    return out


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def replay(path: str, reps: int) -> dict:
    """CPU ms per build_candidates call and per online step on the captured inputs, and whether the
    outputs are the captured ones (candidates bit for bit; choices: index, flags, L, d2 bit for bit,
    the reported joints' largest difference in metres)."""
    with open(path, "rb") as fh:
        d = pickle.load(fh)
    out: dict = {}
    for meas, p, fwd, Lp, ref in d["bc"]:
        got = build_candidates(meas, p, fwd, L_prior=Lp)
        for f in ("frame", "mode", "branch", "reasons"):
            assert getattr(got, f) == getattr(ref, f), f
        for f in ("joints", "L", "residual", "plausible", "reproj_px"):
            assert _same(getattr(got, f), getattr(ref, f)), f
    out["build_candidates_identical"] = True
    ts = []
    for _ in range(reps):
        t = time.process_time()
        for meas, p, fwd, Lp, _ in d["bc"]:
            build_candidates(meas, p, fwd, L_prior=Lp)
        ts.append(1e3 * (time.process_time() - t) / len(d["bc"]))
    out["build_candidates_cpu_ms_per_call"] = round(min(ts), 3)

    def run():
        tr, up = copy.deepcopy(d["state"]["tracker"]), copy.deepcopy(d["state"]["update"])
        chosen = []
        t = time.process_time()
        for cands, extra, meas, _ in d["steps"]:
            ch = tr.step(cands, extra, None if up is None else up.bound(meas))
            if up is not None and ch.index >= 0:
                up.observe(cands.joints[ch.index])
            chosen.append(ch)
        return chosen, 1e3 * (time.process_time() - t) / len(d["steps"])

    chosen, _ = run()
    worst = 0.0
    for ch, (_, _, _, ref) in zip(chosen, d["steps"]):
        assert ch.index == ref.index and ch.flags == ref.flags, (ch, ref)
        assert _same(ch.L, ref.L) and _same(ch.mahalanobis, ref.mahalanobis), (ch, ref)
        assert np.array_equal(np.isnan(ch.joints), np.isnan(ref.joints))
        if np.isfinite(ch.joints).any():
            worst = max(worst, float(np.nanmax(np.abs(ch.joints - ref.joints))))
    out["choices_identical"] = True
    out["joints_max_diff_m"] = worst
    out["online_step_cpu_ms_per_frame"] = round(min(run()[1] for _ in range(reps)), 3)
    out["calls"] = {"build_candidates": len(d["bc"]), "online_steps": len(d["steps"])}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--recording", help="folder of the demo recording (benchmarks/pipeline.py's)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--reps", type=int, default=3, help="replay repetitions (the fastest is reported)")
    ap.add_argument("what", choices=("stages", "capture", "replay"))
    ap.add_argument("file", nargs="?", help="capture: the file to write; replay: the file to read")
    args = ap.parse_args()
    if args.what in ("capture", "replay") and not args.file:
        ap.error(f"{args.what} needs a file")
    if args.what == "replay":
        res = replay(args.file, args.reps)
    else:
        res = stages(_recording(args.recording, args.frames), args.file if args.what == "capture" else None)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
