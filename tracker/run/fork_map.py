"""Pure work computed by a forked child beside this process: :class:`Forked` (one call),
:func:`fork_map` (``[fn(x) for x in items]`` with the second half in the child), :func:`fork_each`
(a child per item after the first) and
:class:`ForkWorker` / :func:`forked_map` (one child serving many such maps of one function).

For the offline pass's costly pure work (benchmarks/README.md, "Pipeline", "A measuring process"
and "The offline pass on two cores"): the child inherits the function and its inputs by the fork,
computes, and sends the result back through a pipe while this process goes on. The result is the
plain call's (the same code on the same inputs). The child's log records are said by this process
when it takes the result, so a run's log holds them once. The fork is ``run.measure_worker``'s
(``fork_child``, with OpenCV single-threaded while a child lives). Where the platform cannot fork
(``measure_worker.can_fork``), when disabled, or when the child fails or its result does not survive
pickling, the call is made here instead: the same result, or the same error, raised here.
"""

from __future__ import annotations

import logging
import os
import signal
import traceback
from contextlib import contextmanager
from typing import Callable, Iterator, Sequence

from tracker.run.measure_worker import (_reemit, _Records, can_fork, capture_logs, fork_child, read_message,
                                        single_cv_thread, write_message)

log = logging.getLogger(__name__)

#: below this many items the fork (a few ms) is not worth it
MIN_ITEMS = 40
#: the share of a map's items that the child computes (0.6 and 0.7 measured slower on the demo's
#: offline pass: benchmarks/README.md, "The offline pass on two cores")
CHILD_SHARE = 0.5


def _outcome(call: Callable[[], object], records: _Records) -> tuple:
    """In a child: ("ok", ``call()``, its log records), or ("error", the traceback, []) (the parent
    then computes it again and raises its own error)."""
    try:
        return ("ok", call(), records.take())
    except BaseException as exc:  # noqa: BLE001 - said by the parent's own computation
        return ("error", "".join(traceback.format_exception(exc)), [])


def _received(fd: int):
    """The child's message on ``fd``, or None when the pipe closed first (the child died)."""
    try:
        return read_message(fd)
    except EOFError:
        return None


def _split(n: int) -> int:
    """The index from which the child computes ``n`` (>= 2) items: at least one item on each side."""
    return min(n - 1, max(1, n - int(round(n * CHILD_SHARE))))


class _Child:
    """A forked child (``pid`` None when there is none) and the read end ``r`` of its pipe; OpenCV
    is tied to one thread until it is reaped."""

    pid: int | None = None

    def _fork(self, work: Callable[[int], None]) -> None:
        self.threads = single_cv_thread()
        # a child whose write fails (the parent gone) ends silently: the parent would compute it
        self.pid, self.r = fork_child(work, None)

    def _mine(self) -> bool:
        """A child is pending and this process forked it (not a child that inherited the object)."""
        return self.pid is not None and self.owner == os.getpid()

    def _reap(self, kill: bool = False) -> None:
        import cv2

        if kill:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        os.close(self.r)
        os.waitpid(self.pid, 0)
        self.pid = None
        cv2.setNumThreads(self.threads)


class Forked(_Child):
    """``fn()`` started in a forked child at construction; :meth:`result` returns its value.

    With ``enabled`` False or no fork possible, ``fn`` runs in :meth:`result` (lazily, here). Take
    the result once; a pending child ties OpenCV to one thread until then.
    """

    def __init__(self, fn: Callable[[], object], *, enabled: bool = True) -> None:
        self.fn, self.owner = fn, os.getpid()
        if enabled and can_fork():
            self._fork(lambda w: write_message(w, _outcome(fn, capture_logs())))

    def result(self):
        if self.pid is None:
            return self.fn()
        try:
            msg = _received(self.r)
        except BaseException:   # interrupted while waiting (Ctrl-C): the child is not waited for
            self.cancel()
            raise
        self._reap()
        if msg is None or msg[0] != "ok":
            log.debug("forked call failed (%s); computed here", None if msg is None else msg[1])
            return self.fn()
        _reemit(msg[2])
        return msg[1]

    def __del__(self) -> None:   # a result never taken (an error in between): the child is stopped
        self.cancel()

    def cancel(self) -> None:
        """Stop a pending child without its result (this process failed meanwhile)."""
        if self._mine():
            self._reap(kill=True)


def fork_map(fn: Callable, items: Sequence, *, min_items: int = MIN_ITEMS, enabled: bool = True) -> list:
    """``[fn(x) for x in items]``, the second half in a forked child (:class:`Forked`) when
    ``enabled``, possible and ``items`` has at least ``min_items`` (and 2) entries."""
    n = len(items)
    if not enabled or n < max(min_items, 2) or not can_fork():
        return [fn(x) for x in items]
    mid = _split(n)
    rest = Forked(lambda: [fn(x) for x in items[mid:]])
    try:
        first = [fn(x) for x in items[:mid]]
    except BaseException:
        rest.cancel()
        raise
    return first + rest.result()


def fork_each(fn: Callable, items: Sequence, *, enabled: bool = True) -> list:
    """``[fn(x) for x in items]`` with every item after the first computed by its own forked child
    (:class:`Forked`), all side by side: for a few costly items of uneven cost (the scale
    hypotheses: the first reuses the streaming pass's candidates, the others rebuild theirs)."""
    rest = [Forked(lambda x=x: fn(x), enabled=enabled) for x in items[1:]]
    try:
        first = [fn(x) for x in items[:1]]
        return first + [f.result() for f in rest]
    except BaseException:
        for f in rest:
            f.cancel()
        raise


class ForkWorker(_Child):
    """A forked child that computes ``fn(x)`` for the items this process sends it, for as long as
    the worker is open: :meth:`map` gives it the second half of a list while this process computes
    the first. For many short maps over one fixed ``fn`` (the proportion search's stage blocks),
    where a fork per map would cost more than it saves. A failed child is not used again (its
    items are computed here); :meth:`close` ends it.
    """

    def __init__(self, fn: Callable, *, enabled: bool = True) -> None:
        self.fn, self.owner = fn, os.getpid()
        if not enabled or not can_fork():
            return
        req_r, req_w = os.pipe()

        def serve(w: int) -> None:
            os.close(req_w)
            records = capture_logs()
            while True:
                items = _received(req_r)
                if items is None:   # closed (or the parent gone)
                    return
                write_message(w, _outcome(lambda: [fn(x) for x in items], records))

        self._fork(serve)
        os.close(req_r)
        self.w = req_w

    def map(self, items: Sequence) -> list:
        """``[fn(x) for x in items]``; from 2 items on, the second half in the child."""
        n = len(items)
        if self.pid is None or n < 2:
            return [self.fn(x) for x in items]
        mid = _split(n)
        try:
            write_message(self.w, list(items[mid:]))
        except OSError:
            self.close()
            return [self.fn(x) for x in items]
        try:
            first = [self.fn(x) for x in items[:mid]]
            msg = _received(self.r)
        except BaseException:
            self.close(kill=True)
            raise
        if msg is None or msg[0] != "ok":
            log.debug("fork worker failed (%s); computed here", None if msg is None else msg[1])
            self.close(kill=True)
            return first + [self.fn(x) for x in items[mid:]]
        _reemit(msg[2])
        return first + msg[1]

    def __del__(self) -> None:
        self.close(kill=True)

    def close(self, kill: bool = False) -> None:
        """End the child (``kill``: without waiting for its current items)."""
        if not self._mine():
            return
        if not kill:
            try:
                write_message(self.w, None)
            except OSError:
                pass
        os.close(self.w)
        self._reap(kill)


@contextmanager
def forked_map(fn: Callable, *, enabled: bool = True) -> Iterator[Callable[[Sequence], list]]:
    """A context giving ``map(items) -> [fn(x) for x in items]``, halves computed by a
    :class:`ForkWorker` while it is open (``enabled`` False or no fork: the plain loop)."""
    worker = ForkWorker(fn, enabled=enabled)
    try:
        yield worker.map
    finally:
        worker.close()
