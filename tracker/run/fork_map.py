"""``[fn(x) for x in items]`` with the second half computed by a forked child, beside this process.

For the offline pass's per-frame work that is pure and costly (the candidates rebuilt per scale
hypothesis: benchmarks/README.md, "Pipeline", "A measuring process"): the child inherits ``fn``
and the items by the fork, computes the items from the middle on and sends their results back
through a pipe while this process computes the first half. The results are those of the plain
loop, in order (the same code on the same inputs). The fork is ``run.measure_worker``'s
(``fork_child``, with OpenCV single-threaded while the child lives). Where the platform cannot fork (``measure_worker.can_fork``),
for fewer than ``min_items`` items, or when ``fn`` or a result does not survive the trip, it is
the plain loop.
"""

from __future__ import annotations

import logging
import os
import pickle
import traceback
from typing import Callable, Sequence

from tracker.run.measure_worker import HEADER, can_fork, fork_child, read_exact, single_cv_thread, write_message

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

    def child_half(w: int) -> None:
        try:
            out = ("ok", [fn(x) for x in items[mid:]])
        except BaseException as exc:  # noqa: BLE001 - said by the parent, which recomputes
            out = ("error", "".join(traceback.format_exception(exc)))
        write_message(w, out)

    threads = single_cv_thread()
    try:
        # a child whose write fails (the parent gone) ends silently: the parent recomputes its half
        pid, r = fork_child(child_half, None)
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
