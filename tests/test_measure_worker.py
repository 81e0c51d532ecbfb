"""Tests of tracker.run.measure_worker: the frames measured in the forked worker are the frames
measured in this process, bit for bit, and the worker never outlives its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.errors import KeypointsError
from tracker.io.config import load_config
from tracker.run.measure_worker import MeasureAhead, can_fork
from tracker.run.prefetch import jpeg_encoder, read_frame
from tracker.run.recording import Recording
from tracker.run.stages import measure_images
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

pytestmark = pytest.mark.skipif(not can_fork(), reason="the image worker forks: Linux with 2 or more CPUs only")


@pytest.fixture(scope="module")
def video_cfg(tmp_path_factory) -> Path:
    """A 12-frame rendered stereo recording, one hand hidden on frames 4-7 (hands mode: the demo's)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=12, hidden_hand=(4, 8)), pixel_noise_px=0.5, seed=2)
    return write_recording(seq, tmp_path_factory.mktemp("mw"), images=True, name="mw12")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _arrays_equal(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


def test_worker_frames_are_the_frames_measured_here(video_cfg):
    cfg = load_config(video_cfg)
    assert cfg.measurements.wrists == "hands"
    views = [cfg.cameras.primary, cfg.cameras.stereo]
    here = Recording(cfg, need_images=True)
    serial = []
    for t in range(12):
        fr = read_frame(here, t, jpeg_encoder(views, 80))
        dets: dict = {}
        serial.append((fr, measure_images(here, t, fr.keypoints, fr.images, fr.flags, dets), dets))
    there = Recording(cfg, need_images=True)
    threads = cv2.getNumThreads()
    with MeasureAhead(there, 12, jpeg_encoder(views, 80), depth=3) as ahead:
        got = [ahead.get(t) for t in range(12)]
        with pytest.raises(ValueError, match="in order: expected frame 12, got 3"):
            ahead.get(3)
    assert _gone(ahead.pid) and cv2.getNumThreads() == threads
    assert ahead.timings["read"] > 0 and ahead.timings["encode"] > 0 and ahead.timings["measure"] > 0
    n_hands = n_outcomes = 0
    for (fr, im, dets), g in zip(serial, got):
        assert g.read.flags == fr.flags and g.read.jpegs == fr.jpegs and g.read.images == {}
        for v in fr.keypoints:
            assert all(x.tobytes() == y.tobytes() for x, y in zip(fr.keypoints[v], g.read.keypoints[v]))
        gi = g.image_measures
        assert gi.sources == im.sources and gi.neck_std_m == im.neck_std_m
        assert gi.hand_outcomes == im.hand_outcomes
        n_outcomes += len(im.hand_outcomes)
        assert _arrays_equal(gi.wrists, im.wrists) and _arrays_equal(gi.wrist_std_m, im.wrist_std_m)
        assert _arrays_equal(gi.neck, im.neck)
        assert dets.keys() == g.detections.keys()
        for v in dets:
            assert all(_arrays_equal(dets[v][k], g.detections[v][k]) for k in dets[v])
        n_hands += int(np.isfinite(im.wrists).all(axis=1).sum())
    assert n_hands >= 10   # not a comparison of NaN: most frames have measured hands
    # what the frames added to the recording's state reaches the parent's
    assert there.frames_read == here.frames_read == 12
    assert n_outcomes > 0   # each wrist seen by both views has its outcome
    assert there.issue_lines() == here.issue_lines()
    here.close()
    there.close()


def test_a_worker_error_is_raised_at_its_frame(video_cfg, monkeypatch):
    cfg = load_config(video_cfg)
    real = Recording.read

    def read(self, t):
        if t == 5:
            raise KeypointsError("cannot read (boom)", path="cam.0005.json")
        return real(self, t)

    monkeypatch.setattr(Recording, "read", read)   # the forked child inherits it
    rec = Recording(cfg, need_images=True)
    ahead = MeasureAhead(rec, 12, None, depth=2)
    got = [ahead.get(t) for t in range(5)]
    assert [f.read.jpegs for f in got] == [{}] * 5
    with pytest.raises(KeypointsError, match=r"^cam\.0005\.json: cannot read \(boom\)$"):
        ahead.get(5)
    ahead.close()
    assert _gone(ahead.pid)
    # stopped early, frames still coming: the child is stopped and reaped
    early = MeasureAhead(Recording(cfg, need_images=True), 10_000, None, depth=1)
    early.get(0)
    t0 = time.monotonic()
    early.close()
    assert _gone(early.pid) and time.monotonic() - t0 < 5.0


def test_the_worker_exits_when_its_parent_is_killed(video_cfg, tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import sys, time
        from tracker.io.config import load_config
        from tracker.run.measure_worker import MeasureAhead
        from tracker.run.recording import Recording
        rec = Recording(load_config({str(video_cfg)!r}), need_images=True)
        ahead = MeasureAhead(rec, 100_000, None, depth=1)
        ahead.get(0)
        print(ahead.pid, flush=True)
        time.sleep(60)
    """))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _gone(child), "the image worker outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_the_stream_gives_the_same_track_with_and_without_the_worker(video_cfg, caplog):
    import logging

    from tracker.run.params import make_params
    from tracker.run.pipeline import open_recording
    from tracker.run.stream import stream

    out = {}
    for mode in ("off", "auto"):
        cfg = load_config(video_cfg, [f'experimental.image_worker="{mode}"'])
        rec = open_recording(cfg, images=True, recorded=False)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="tracker"):
            res, timings = stream(rec, make_params(cfg, rec.cameras, rec.views), None, keep=True, images=False,
                                  n_frames=rec.n_frames)
        rec.close()
        msgs = [r.getMessage() for r in caplog.records if r.name == "tracker.run.stages"]
        out[mode] = (res, res.hand_outcomes, msgs, timings)
    (a, ha, ma, _), (b, hb, mb, tb) = out["off"], out["auto"]
    assert a.online.tobytes() == b.online.tobytes() and np.isfinite(a.online).any()
    assert a.flags == b.flags and a.modes == b.modes and ha == hb and sum(ha.values()) > 0
    assert [m.wrists.tobytes() for m in a.measurements] == [m.wrists.tobytes() for m in b.measurements]
    # the worker's log records are said here, as the main thread's were
    assert ma == mb and any(m.startswith("hand depth") for m in mb)
    assert tb["measure"] > 0 and tb["read"] > 0 and "read_wait" in tb


@pytest.fixture(scope="module")
def long_video_cfg(tmp_path_factory) -> Path:
    """A 240-frame rendered stereo recording (long enough to be stopped while it runs)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=240), pixel_noise_px=0.5, seed=4)
    return write_recording(seq, tmp_path_factory.mktemp("mwl"), images=True, name="mw240")


def _group_gone(pgid: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_sigterm_stops_the_worker_with_its_run_and_keeps_the_recording(long_video_cfg, tmp_path):
    from tracker.review.viewer import verify

    out = tmp_path / "term.rrd"
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen([sys.executable, "-m", "tracker", "run", str(long_video_cfg), "--out", str(out),
                             "--online", "--no-progress"], cwd=repo, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and proc.poll() is None:
            part = tmp_path / "term.partial.rrd"   # where the run writes until it ends
            if part.exists() and part.stat().st_size > 300_000:   # frames with images are being logged
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be stopped: " + proc.stderr.read()[-500:]
        proc.send_signal(signal.SIGTERM)   # the main process only: it stops its worker itself
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode in (130, 143), stderr
    assert "interrupted" in stdout
    assert "Traceback" not in stderr and "image worker" not in stderr
    assert _group_gone(proc.pid), "the image worker outlived its stopped run"
    ok, msg = verify(out)
    assert ok, msg


def test_fork_map_is_the_plain_loop():
    from tracker.run.fork_map import fork_map

    items = [np.arange(i, i + 5, dtype=np.float64) for i in range(101)]
    fn = lambda x: (np.sqrt(x) * 1.1, float(x.sum()))   # noqa: E731
    want = [fn(x) for x in items]
    got = fork_map(fn, items)
    assert len(got) == 101 and all(a[0].tobytes() == b[0].tobytes() and a[1] == b[1] for a, b in zip(got, want))
    # a failure in the child's half is computed again here: the same results, or the same error
    parent = os.getpid()

    def fails_in_child(x):
        if os.getpid() != parent:
            raise RuntimeError("child only")
        return float(x.sum())

    assert fork_map(fails_in_child, items) == [float(x.sum()) for x in items]

    def always(x):
        raise ValueError("bad item")

    with pytest.raises(ValueError, match="bad item"):
        fork_map(always, items)


def test_hand_coverage_counts_the_outcomes_it_is_given(video_cfg):
    # pure: the summary's hands figures from the stream's counted outcomes, the pair's names in the reasons
    from tracker.run.stages import hand_coverage

    cfg = load_config(video_cfg)
    cov = hand_coverage(cfg, {"ok:hand-patch": 6, "ok:hand-stereo": 1, "not-detected:stereo": 3})
    assert cov["wrist_frames"] == 10 and cov["measured"] == 7 and cov["share"] == 0.7
    assert cov["by_source"] == {"hand-patch": 6, "hand-stereo": 1}
    assert cov["no_hand"] == {f"not-detected:{cfg.cameras.stereo}": 3}
    assert hand_coverage(cfg, {}) is None
