"""``[fn(x) for x in items]`` with the second half computed by a forked child, beside this process.

For the offline pass's per-frame work that is pure and costly (the candidates rebuilt per scale
hypothesis: benchmarks/README.md, "Pipeline", "A measuring process"): the child inherits ``fn``
and the items by the fork, computes the items from the middle on and sends their results back
through a pipe while this process computes the first half. The results are those of the plain
loop, in order (the same code on the same inputs). The fork follows ``run.measure_worker``'s
rules (OpenCV single-threaded while the child lives, the inherited objects frozen out of the
child's garbage collector, ``os._exit``). Where the platform cannot fork (``measure_worker.can_fork``),
for fewer than ``min_items`` items, or when ``fn`` or a result does not survive the trip, it is
the plain loop.
"""

from __future__ import annotations

import gc
import logging
import os
import pickle
import signal
import sys
import traceback
import warnings
from typing import Callable, Sequence

from tracker.run.measure_worker import HEADER, can_fork, read_exact, write_message

log = logging.getLogger(__name__)

#: below this many items the fork (a few ms) is not worth it
MIN_ITEMS = 40


def fork_map(fn: Callable, items: Sequence, *, min_items: int = MIN_ITEMS, enabled: bool = True) -> list:
    """``[fn(x) for x in items]``, the second half in a forked child when ``enabled`` and possible."""
    n = len(items)
    if not enabled or n < max(min_items, 2) or not can_fork():
        return [fn(x) for x in items]
    import cv2

    mid = n // 2
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)   # OpenCV's pool does not survive a fork (run.measure_worker)
    try:
        r, w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
        if pid == 0:   # the child: items mid .. n - 1
            code = 1
            try:
                os.close(r)
                gc.freeze()
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                try:
                    out = ("ok", [fn(x) for x in items[mid:]])
                except BaseException as exc:  # noqa: BLE001 - said by the parent, which recomputes
                    out = ("error", "".join(traceback.format_exception(exc)))
                write_message(w, out)
                code = 0
            except BaseException:  # noqa: BLE001 - the parent sees the pipe close and recomputes
                pass
            finally:
                os._exit(code)
        os.close(w)
        try:
            first = [fn(x) for x in items[:mid]]
            msg = None
            head = read_exact(r, HEADER.size)
            if head is not None:
                body = read_exact(r, HEADER.unpack(head)[0])
                msg = pickle.loads(body) if body is not None else None
        finally:
            os.close(r)
            os.waitpid(pid, 0)
    finally:
        cv2.setNumThreads(threads)
    if msg is None or msg[0] != "ok" or len(msg[1]) != n - mid:
        log.debug("fork_map: the child's half failed (%s); computed here", None if msg is None else msg[1])
        return first + [fn(x) for x in items[mid:]]
    return first + msg[1]
