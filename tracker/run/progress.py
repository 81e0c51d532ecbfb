"""The live status line on stderr: the streaming pass's bar, the offline pass's phase, and log
records that do not collide with either.

A status line is drawn only when stderr is a terminal; piped or redirected stderr gets no
carriage return and no escape sequence, only the log records. One line is live at a time
(:data:`_ACTIVE`); :class:`LogHandler` (installed by the CLI) clears it before writing a log
record and draws it again after, so a warning never ends up glued to the bar.
"""

from __future__ import annotations

import logging
import sys
import threading
import time

#: the one status line on screen now (None: nothing drawn)
_ACTIVE: "StatusLine | None" = None
_LOCK = threading.RLock()
_CLEAR = "\r\x1b[K"   # carriage return, erase to the end of the line
#: the logger of what the tool says it is doing (INFO; the CLI shows it as ``tracker: message``)
NOTICE_LOGGER = "tracker.notice"


def notice(message: str, *args) -> None:
    """Tell the user what the tool is doing (shown by the CLI; silent for a library caller)."""
    logging.getLogger(NOTICE_LOGGER).info(message, *args)


class StatusLine:
    """One redrawable line on stderr (drawn only if ``enabled`` and stderr is a terminal)."""

    def __init__(self, enabled: bool) -> None:
        try:
            self.enabled = bool(enabled) and bool(sys.stderr.isatty())
        except (AttributeError, ValueError):   # replaced or closed stderr
            self.enabled = False
        self.text = ""

    def show(self, text: str) -> None:
        """Draw ``text`` in place of the current line."""
        global _ACTIVE
        if not self.enabled:
            return
        with _LOCK:
            self.text = text
            _ACTIVE = self
            sys.stderr.write(_CLEAR + text)
            sys.stderr.flush()

    def finish(self, text: str | None = None) -> None:
        """End the line (with ``text`` as its last state, if given) and leave it on screen."""
        global _ACTIVE
        if not self.enabled:
            return
        with _LOCK:
            if text is not None:
                self.text = text
                sys.stderr.write(_CLEAR + text)
            if self.text:
                sys.stderr.write("\n")
                sys.stderr.flush()
            self.text = ""
            if _ACTIVE is self:
                _ACTIVE = None


def end_active_line() -> None:
    """Leave the live status line (if any) as it is and move to a fresh line (before an error)."""
    with _LOCK:
        if _ACTIVE is not None:
            _ACTIVE.finish()


class Progress:
    """The streaming pass's bar: ``[####....] 40/100 frames  85.2 fps``, redrawn at most 5 times a second."""

    def __init__(self, total: int, enabled: bool, *, width: int = 30) -> None:
        self.total, self.width = int(total), int(width)
        self.line = StatusLine(enabled)
        self.enabled = self.line.enabled
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, i: int) -> None:
        """Frame ``i`` (0-based) is done."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.2 and i + 1 < self.total:
            return
        self.last = now
        self.line.show(self._text(i + 1, now))

    def _text(self, done: int, now: float) -> str:
        fps = done / max(now - self.t0, 1e-9)
        k = int(self.width * done / max(self.total, 1))
        return f"[{'#' * k}{'.' * (self.width - k)}] {done}/{self.total} frames {fps:6.1f} fps"

    def close(self) -> None:
        self.line.finish()


class Phase:
    """A named phase with its elapsed time, ``offline pass ... 1.4 s``, ticking while it runs.

    Use as a context manager; on a terminal it ends as ``offline pass: 2.41 s``. Off a terminal
    it draws nothing.
    """

    def __init__(self, name: str, enabled: bool, *, tick_s: float = 0.2) -> None:
        self.name, self.tick_s = name, float(tick_s)
        self.line = StatusLine(enabled)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = 0.0

    def __enter__(self) -> "Phase":
        self.t0 = time.perf_counter()
        if self.line.enabled:
            self.line.show(f"{self.name} ...")
            self._thread = threading.Thread(target=self._tick, name=f"phase:{self.name}", daemon=True)
            self._thread.start()
        return self

    def _tick(self) -> None:
        while not self._stop.wait(self.tick_s):
            self.line.show(f"{self.name} ... {time.perf_counter() - self.t0:.1f} s")

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.line.finish(f"{self.name}: {time.perf_counter() - self.t0:.2f} s")


class LogHandler(logging.StreamHandler):
    """A stderr handler that clears the live status line before a record and redraws it after.

    Every record is shown: a recording's inputs are opened once per run, so each of their
    warnings comes once, and per-frame problems are grouped by ``run.recording.InputIssues``.
    """

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr   # follow a replaced stderr (tests capture it)
        with _LOCK:
            line = _ACTIVE
            if line is not None and line.enabled and line.text:
                self.stream.write(_CLEAR)
            super().emit(record)
            if line is not None and line.enabled and line.text and _ACTIVE is line:
                self.stream.write(line.text)
                self.stream.flush()


class CliFormatter(logging.Formatter):
    """``tracker: message`` for notices (INFO of the ``tracker.notice`` logger), ``tracker:
    WARNING: message`` otherwise; always one line."""

    def format(self, record: logging.LogRecord) -> str:
        if record.exc_info and record.levelno >= logging.ERROR:   # an unexpected failure keeps its traceback
            return f"tracker: {record.levelname}: {super().format(record)}"
        msg = " ".join(record.getMessage().split("\n"))
        if record.levelno < logging.WARNING:
            return f"tracker: {msg}"
        return f"tracker: {record.levelname}: {msg}"
