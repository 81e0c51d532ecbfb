"""The chain solver's numba kernels made ready in a background thread, while the recording opens.

numba compiles the kernels on their first call and caches them on disk
(``tracker/geometry/__pycache__/*.nbi, *.nbc``). On a fresh install that first call takes
about 20 s; with the cache it takes well under a second. :func:`start` makes one small solve
call in a daemon thread, so the compilation overlaps reading and opening the recording (and,
for ``tracker demo``, writing it); :func:`wait` joins it before the first real solve. When numba
actually compiles (a cache miss, seen through numba's ``numba:compile`` event) and the run has
waited 0.3 s on it, the user is told once, as a notice: "compiling the chain solver (first run
only) ...".

One warm-up per process; calling :func:`start` again does nothing.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from tracker.run.progress import notice

log = logging.getLogger(__name__)

MESSAGE = "compiling the chain solver (first run only) ..."

_lock = threading.Lock()
_state: "_Warmup | None" = None


class _Warmup:
    def __init__(self, announce: bool, announce_after_s: float) -> None:
        self.announce, self.announce_after_s = announce, float(announce_after_s)
        self.compiled = False   # numba compiled (a cache miss), set from numba's compile event
        self.done = threading.Event()
        self.seconds = 0.0
        self.thread = threading.Thread(target=self._run, name="solver-warmup", daemon=True)

    def _run(self) -> None:
        t0 = time.perf_counter()
        try:
            from numba.core import event

            from tracker.geometry.chain_solver import solve_chain

            warmup = self

            class Listener(event.Listener):
                def on_start(self, ev) -> None:  # a cache miss: numba compiles a kernel
                    warmup.compiled = True

                def on_end(self, ev) -> None:
                    pass

            listener = Listener()
            event.register("numba:compile", listener)
            try:
                warm_solve(solve_chain)
            finally:
                event.unregister("numba:compile", listener)
        except Exception:  # noqa: BLE001 - the real solve reports any error; the warm-up only compiles
            log.debug("solver warm-up failed", exc_info=True)
        finally:
            self.seconds = time.perf_counter() - t0
            self.done.set()


def warm_solve(solve_chain) -> None:
    """One small solve of a 4-joint chain, one frame, serial: the kernels the streaming pass and
    the offline pass call (the parallel batch kernel is left to compile when first used)."""
    d = np.array([[0.3, 0.1, 1.0], [0.1, 0.2, 1.0], [-0.1, 0.2, 1.0], [-0.3, 0.1, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    solve_chain(np.array([0.4, 0.0, 2.0]), np.array([-0.4, 0.0, 2.0]), np.zeros((4, 3)), d,
                np.array([0.28, 0.37, 0.24, 0.24, 0.37]), (0.8, 1.2), parallel=False)


def start(*, announce: bool = True, announce_after_s: float = 0.3) -> None:
    """Start the warm-up in a background thread (once per process).

    announce : say :data:`MESSAGE` (a notice) when :func:`wait` has waited ``announce_after_s``
    seconds on a numba compilation.
    """
    global _state
    with _lock:
        if _state is not None:
            return
        _state = _Warmup(announce, announce_after_s)
        _state.thread.start()


def wait() -> float:
    """Join the warm-up, if one was started; returns the seconds waited when numba compiled, else 0.

    While numba is compiling and the warm-up has not finished ``announce_after_s`` seconds into
    the wait, the user is told once (:data:`MESSAGE`). Told here, where the run would otherwise
    sit silent, and not from the thread: a run that stops on bad input says nothing about it.
    """
    st = _state
    if st is None:
        return 0.0
    t0 = time.perf_counter()
    told = not st.announce
    while not st.done.wait(0.05):
        if not told and st.compiled and time.perf_counter() - t0 >= st.announce_after_s:
            notice(MESSAGE)
            told = True
    return time.perf_counter() - t0 if st.compiled else 0.0


def compiled() -> bool:
    """Whether the warm-up had to compile (a numba cache miss)."""
    return _state is not None and _state.compiled
