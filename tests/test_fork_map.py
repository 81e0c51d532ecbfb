"""Tests of tracker.run.fork_map: work computed by a forked child is the plain call's, the child's
log records are said once by this process, and a failed child's work is computed here."""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from tracker.run.fork_map import Forked, ForkWorker, fork_each, forked_map
from tracker.run.measure_worker import can_fork

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs fork (Linux, 2 or more CPUs)")
log = logging.getLogger("tracker.test_fork_map")


def test_forked_gives_the_call_and_its_log_once(caplog):
    parent = os.getpid()

    def work():
        log.warning("computed in %s", "child" if os.getpid() != parent else "parent")
        return np.sqrt(np.arange(10.0)) * 1.1

    with caplog.at_level(logging.INFO):
        f = Forked(work)
        assert f.pid is not None and f.pid != parent
        got = f.result()
    assert got.tobytes() == (np.sqrt(np.arange(10.0)) * 1.1).tobytes()
    assert [r.getMessage() for r in caplog.records if r.name == log.name] == ["computed in child"]
    assert f.pid is None


def test_a_failed_child_is_computed_here_and_an_error_raised_here():
    parent = os.getpid()

    def child_fails():
        if os.getpid() != parent:
            raise RuntimeError("child only")
        return "here"

    assert Forked(child_fails).result() == "here"

    def always():
        raise ValueError("bad input")

    with pytest.raises(ValueError, match="bad input"):
        Forked(always).result()
    assert Forked(lambda: 3, enabled=False).pid is None and Forked(lambda: 3, enabled=False).result() == 3


def test_cancel_ends_a_pending_child():
    import time

    f = Forked(lambda: time.sleep(30))
    pid = f.pid
    t0 = time.perf_counter()
    f.cancel()
    assert time.perf_counter() - t0 < 5 and f.pid is None
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


def test_a_fork_worker_serves_many_maps_with_the_plain_results(caplog):
    parent = os.getpid()
    where = []

    def fn(x):
        if os.getpid() != parent:
            log.info("item %d in the child", x)
        return np.full(3, x, dtype=np.float64) ** 0.5

    with caplog.at_level(logging.INFO):
        with forked_map(fn) as m:
            for n in (0, 1, 2, 7, 40):
                got = m(list(range(n)))
                where.append(len(got))
                assert all(g.tobytes() == fn(x).tobytes() for g, x in zip(got, range(n)))
    assert where == [0, 1, 2, 7, 40]
    child = [r.getMessage() for r in caplog.records if r.name == log.name]
    # the child computed the second half of each map of 2 or more items, said here once
    assert child == [f"item {x} in the child" for n in (2, 7, 40) for x in range(n // 2, n)]


def test_a_fork_worker_whose_child_fails_computes_here_and_stops_using_it():
    parent = os.getpid()

    def fn(x):
        if os.getpid() != parent and x == 5:
            os._exit(3)   # the child dies
        return x * 2

    w = ForkWorker(fn)
    assert w.pid is not None
    assert w.map(list(range(8))) == [x * 2 for x in range(8)]
    assert w.pid is None                     # closed: later maps run here
    assert w.map([1, 2, 3]) == [2, 4, 6]
    w.close()

    def bad(x):
        raise KeyError(x)

    with forked_map(bad) as m, pytest.raises(KeyError):
        m([1, 2, 3, 4])


def test_a_child_forked_after_a_parallel_solve_solves_serially(capfd):
    """numba's OpenMP layer terminates a forked child on its first parallel call ("Terminating:
    fork() called from a process already using GNU OpenMP"): after the parent ran the parallel
    kernel, a child's solve of 64 or more frames runs serially and gives the parent's roots."""
    from tracker.geometry.chain_solver import solve_chain

    rng = np.random.default_rng(2)
    F = 80
    A = np.array([0.3, 0.0, 2.0]) + 0.01 * rng.standard_normal((F, 3))
    B = np.array([-0.3, 0.0, 2.0]) + 0.01 * rng.standard_normal((F, 3))
    P = np.array([[0.3, 0.25, 2.1], [0.18, 0.5, 2.1], [-0.18, 0.5, 2.1], [-0.3, 0.25, 2.1]])
    P = P + 0.01 * rng.standard_normal((F, 4, 3))
    O, D = np.zeros((F, 4, 3)), P / np.linalg.norm(P, axis=-1, keepdims=True)
    m = np.array([0.26, 0.30, 0.36, 0.30, 0.26])
    here = solve_chain(A, B, O, D, m, (0.7, 1.3), parallel=True)
    parent = os.getpid()

    def child_solve():
        assert os.getpid() != parent
        return solve_chain(A, B, O, D, m, (0.7, 1.3)).L

    got = Forked(child_solve).result()
    assert got.tobytes() == here.L.tobytes()
    assert "Terminating" not in capfd.readouterr().err


def _forked_children(pid: int) -> list[int]:
    """The children of ``pid`` that are forks of it (the same command line; the solver warm-up's
    compiling helper, a child too on a cold cache, runs another one)."""
    try:
        me = Path(f"/proc/{pid}/cmdline").read_bytes()
        kids = [int(c) for t in Path(f"/proc/{pid}/task").iterdir()
                for c in (t / "children").read_text().split()]
        return [k for k in kids if Path(f"/proc/{k}/cmdline").read_bytes() == me]
    except OSError:
        return []


def test_ctrl_c_in_the_offline_pass_stops_its_children(tmp_path):
    """Ctrl-C (SIGINT to the process group) while the offline pass has forked children: the run
    exits 130 with one line, keeping the online track (the summary printed), and no process of its
    group outlives it."""
    import subprocess
    import sys
    import time

    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    from tracker.geometry.chain_solver import solve_chain
    from tracker.run.solver_warmup import warm_solve

    warm_solve(solve_chain)   # the kernels in numba's cache: the run below compiles nothing
    seq = make_sequence(RigSpec(), MotionSpec(frames=300), pixel_noise_px=0.5, seed=6)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="kp300")
    repo = Path(__file__).resolve().parents[1]
    # started as from a terminal: a background job (CI's `cmd &`) inherits SIGINT ignored, and
    # Python then installs no KeyboardInterrupt handler (the run rightly ignores Ctrl-C there)
    proc = subprocess.Popen([sys.executable, "-m", "tracker", "run", str(cfg), "--out", str(tmp_path / "a.rrd"),
                             "--no-progress"], cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.monotonic()
        # keypoints only: no image worker, so a child is the offline pass's
        while time.monotonic() - t0 < 120 and proc.poll() is None and not _forked_children(proc.pid):
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before its offline pass forked: " + proc.stderr.read()[-500:]
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, (stdout[-800:], stderr)
    assert "Traceback" not in stderr, stderr
    assert stderr.splitlines() == ["tracker: WARNING: interrupted in the offline pass: keeping the online track "
                                   "of every frame"], stderr
    assert "recording kp300: 300 frames (interrupted)" in stdout, stdout[-800:]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("a forked child outlived its interrupted run")


def test_fork_each_gives_each_item_after_the_first_its_own_child():
    parent = os.getpid()
    got = fork_each(lambda x: (x * x, os.getpid()), [3, 4, 5])
    assert [g[0] for g in got] == [9, 16, 25]
    pids = [g[1] for g in got]
    assert pids[0] == parent and len({parent, *pids[1:]}) == 3
    assert fork_each(lambda x: (x, os.getpid()), [1, 2], enabled=False) == [(1, parent), (2, parent)]
    assert fork_each(lambda x: x, []) == []

    def bad(x):
        if x == 0:
            raise ValueError("first item")
        return x

    with pytest.raises(ValueError, match="first item"):
        fork_each(bad, [0, 1, 2])
