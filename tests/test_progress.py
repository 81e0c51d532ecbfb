"""The terminal: the progress bar and the offline phase on a TTY only, log records that do not
collide with them, Python warnings as one line, and the solver's first-run notice."""

from __future__ import annotations

import io
import logging
import os
import re
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

from tracker.run import progress, solver_warmup
from tracker.run.progress import CliFormatter, LogHandler, Phase, Progress

REPO = Path(__file__).resolve().parents[1]


class FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def fake_tty(monkeypatch) -> FakeTTY:
    """sys.stderr replaced by a terminal-like buffer (in the test body: pytest's capture resets
    sys.stderr after the fixtures' setup)."""
    stream = FakeTTY()
    monkeypatch.setattr(sys, "stderr", stream)
    return stream


def _logger(name: str) -> logging.Logger:
    lg = logging.getLogger(name)
    lg.handlers = []
    h = LogHandler()
    h.setFormatter(CliFormatter())
    lg.addHandler(h)
    lg.propagate = False
    lg.setLevel(logging.INFO)
    return lg


def test_a_log_record_clears_the_bar_and_redraws_it(monkeypatch):
    tty = fake_tty(monkeypatch)
    lg = _logger("tracker.test.bar")
    bar = Progress(10, True)
    assert bar.enabled
    bar.update(0)
    lg.warning("cam_01: no people")
    bar.update(9)
    bar.close()
    out = tty.getvalue()
    bar1 = "[###" + "." * 27 + "] 1/10 frames"
    assert out.startswith("\r\x1b[K" + bar1)
    # the record starts on a cleared line, and the bar comes back after it
    i = out.index("tracker: WARNING: cam_01: no people\n")
    assert out[i - 4:i] == "\r\x1b[K" and out[i:].split("\n", 1)[1].startswith(bar1)
    assert "10/10 frames" in out and out.endswith("\n")
    assert progress._ACTIVE is None


def test_phase_ticks_and_ends_with_its_time(monkeypatch):
    tty = fake_tty(monkeypatch)
    lg = _logger("tracker.test.phase")
    with Phase("offline pass", True, tick_s=0.02):
        time.sleep(0.1)
        lg.warning("boom")
    out = tty.getvalue()
    assert out.startswith("\r\x1b[Koffline pass ...")
    assert re.search(r"offline pass \.\.\. 0\.\d s", out)
    assert "\r\x1b[Ktracker: WARNING: boom\n" in out
    assert re.search(r"\r\x1b\[Koffline pass: 0\.\d\d s\n$", out)


def test_nothing_drawn_off_a_terminal(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    lg = _logger("tracker.test.pipe")
    bar = Progress(5, True)
    assert not bar.enabled
    for i in range(5):
        bar.update(i)
    with Phase("offline pass", True):
        lg.warning("x")
    bar.close()
    assert stream.getvalue() == "tracker: WARNING: x\n"


def test_every_warning_is_shown_and_notices_have_no_level(monkeypatch):
    """No dedupe in the handler: a warning logged twice is shown twice (the run opens its inputs
    once, tests/test_pipeline.py::test_input_warnings_are_said_once_per_run)."""
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    lg = _logger("tracker.test.once")
    lg.warning("calibration.toml: no image size")
    lg.warning("calibration.toml: no image size")
    lg.info("compiling")
    lg.warning("two\nlines")
    assert stream.getvalue() == ("tracker: WARNING: calibration.toml: no image size\n" * 2
                                 + "tracker: compiling\ntracker: WARNING: two lines\n")


def test_a_python_warning_becomes_one_line(capsys):
    from tracker import cli

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        cli._setup_logging()
        import numpy as np

        np.nanmedian(np.full(3, np.nan))
    err = capsys.readouterr().err
    assert re.fullmatch(r"tracker: WARNING: All-NaN slice encountered \(RuntimeWarning at test_progress\.py:\d+\)\n",
                        err), err


def _pty_run(*args: str, timeout_s: float = 240) -> tuple[int, str, str]:
    """Run ``tracker`` with stderr on a pseudo-terminal; (exit code, stdout, raw stderr bytes as text)."""
    import pty

    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "tracker", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=slave, env=env, text=True)
    os.close(slave)
    buf = bytearray()

    def read() -> None:
        while True:
            try:
                b = os.read(master, 4096)
            except OSError:   # EIO once the child closed the terminal
                return
            if not b:
                return
            buf.extend(b)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    out, _ = proc.communicate(timeout=timeout_s)
    reader.join(timeout=10)
    os.close(master)
    return proc.returncode, out, buf.decode("utf-8", "replace")


def test_progress_on_a_pty_and_log_lines_apart(tmp_path):
    """On a terminal: the bar, the offline phase with its time, and every log record on a line of
    its own (the bar is cleared before it). The recording has nobody in its primary view, so the
    streaming pass warns and the run ends with an error (two records at least)."""
    pytest.importorskip("pty")
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=60), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="pty")
    for f in sorted((cfg.parent / "pose" / "cam0_json").glob("*.json")):
        f.write_text('{"version":1.3,"people":[]}')
    code, out, err = _pty_run("run", str(cfg), "--out", str(tmp_path / "p.rrd"))
    assert code == 1, err
    assert "recording pty: 60 frames" in out and "\r" not in out
    assert "\r\x1b[K[" in err and "60/60 frames" in err, err
    assert re.search(r"\r\x1b\[Koffline pass: \d+\.\d\d s", err), err
    records = [m.start() for m in re.finditer("tracker: ", err)]
    assert len(records) >= 2, err
    for i in records:   # each record starts a line: after a newline or a cleared line
        assert i == 0 or err[:i].endswith("\n") or err[:i].endswith("\r\x1b[K"), repr(err[max(0, i - 40):i + 20])
    for line in err.replace("\r\n", "\n").split("\n"):   # no bar text after a record on its line
        if "tracker: " in line:
            assert not re.search(r"\] \d+/\d+ frames", line.split("tracker: ", 1)[1]), repr(line)
            assert "offline pass" not in line.split("tracker: ", 1)[1], repr(line)


def test_cache_check_follows_numbas_index(tmp_path, monkeypatch):
    """cache_is_warm reads numba's own index: absent before the first call, present after it,
    stale once the source changes."""
    src = tmp_path / "kernelmod.py"
    src.write_text("from numba import njit\n\n@njit(cache=True)\ndef k(x):\n    return x + 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    mod = importlib.import_module("kernelmod")
    assert not solver_warmup.cache_is_warm((mod.k,))
    assert mod.k(1.0) == 2.0
    assert solver_warmup.cache_is_warm((mod.k,))
    time.sleep(0.01)
    src.write_text(src.read_text().replace("1.0", "2.0") + "\n")
    sys.modules.pop("kernelmod")
    mod = importlib.import_module("kernelmod")
    assert not solver_warmup.cache_is_warm((mod.k,))
    assert not solver_warmup.cache_is_warm((len,))   # not a numba kernel: cannot tell, so cold


@pytest.mark.parametrize("warm", [False, True])
def test_warmup_says_so_only_when_the_run_waits_on_a_compile(monkeypatch, caplog, warm):
    spawned = []

    def fake_spawn():   # a helper that takes 0.6 s
        spawned.append(subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.6)"]))
        return spawned[-1]

    monkeypatch.setattr(solver_warmup, "_state", None)
    monkeypatch.setattr(solver_warmup, "cache_is_warm", lambda kernels=None: warm)
    monkeypatch.setattr(solver_warmup, "_spawn", fake_spawn)
    with caplog.at_level(logging.INFO, logger="tracker.notice"):
        solver_warmup.start()
        solver_warmup.start()   # once per process
        waited = solver_warmup.wait()
        again = solver_warmup.wait()
    notices = [r.getMessage() for r in caplog.records if r.name == "tracker.notice"]
    assert len(spawned) == (0 if warm else 1)
    assert solver_warmup._state.compile_first is (not warm)   # numba's cache lacked the kernels
    # the helper's 0.6 s plus its interpreter's start: under 5 s, so no progress line in between
    assert [n.split(" (")[0] for n in notices] == ([] if warm else [solver_warmup.MESSAGE.split(" (")[0],
                                                                    "chain solver compiled"])
    assert (waited >= 0.3) is (not warm) and again == 0.0
    assert solver_warmup.MESSAGE.startswith("compiling the chain solver (first run only; 20-60 s")


def test_warmup_prints_a_line_every_few_seconds_while_it_compiles(monkeypatch, caplog):
    """A long compile never leaves the terminal silent for more than PROGRESS_EVERY_S (issue 29)."""
    monkeypatch.setattr(solver_warmup, "_state", None)
    monkeypatch.setattr(solver_warmup, "PROGRESS_EVERY_S", 0.2)
    monkeypatch.setattr(solver_warmup, "cache_is_warm", lambda kernels=None: False)
    monkeypatch.setattr(solver_warmup, "_spawn", lambda: subprocess.Popen([sys.executable, "-c",
                                                                           "import time; time.sleep(1.2)"]))
    with caplog.at_level(logging.INFO, logger="tracker.notice"):
        solver_warmup.start(announce_after_s=0.1)
        solver_warmup.wait()
    times = [r.created for r in caplog.records if r.name == "tracker.notice"]
    msgs = [r.getMessage() for r in caplog.records if r.name == "tracker.notice"]
    assert msgs[0] == solver_warmup.MESSAGE and msgs[-1].startswith("chain solver compiled (")
    assert len(msgs) >= 5 and all(m.startswith("compiling the chain solver: ") for m in msgs[1:-1]), msgs
    # no gap between lines beyond the period plus the 0.05 s poll and scheduling slack on a loaded machine
    assert max(b - a for a, b in zip(times, times[1:])) < 0.2 + 0.25, msgs


def test_warmup_helper_runs_as_a_module():
    r = subprocess.run([sys.executable, "-m", "tracker.run.solver_warmup"], cwd=REPO, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=300)
    assert r.returncode == 0 and r.stdout == "" and r.stderr == "", r.stderr
    assert solver_warmup.cache_is_warm()   # it wrote (or found) the solver's cache


def test_warmup_solve_runs_the_real_solver():
    from tracker.geometry.chain_solver import solve_chain

    got = []

    def spy(*a, **k):
        got.append(solve_chain(*a, **k))
        return got[-1]

    solver_warmup.warm_solve(spy)
    assert got and got[0].L.shape == (16, 4)
