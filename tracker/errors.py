"""The project's exceptions: every user-facing failure is one of these.

The CLI prints ``str(exc)`` as one line on stderr and exits with code 1.
Messages name the file (when there is one) and the field.
"""

from __future__ import annotations


class TrackerError(Exception):
    """Base class: bad input a user can fix. ``str()`` is a one-line message."""

    def __init__(self, message: str, *, path: object | None = None, field: str | None = None):
        self.message, self.path, self.field = message, None if path is None else str(path), field
        parts = []
        if self.path:
            parts.append(self.path)
        if field:
            parts.append(field)
        prefix = ": ".join(parts)
        text = f"{prefix}: {message}" if prefix else message
        super().__init__(" ".join(text.split()))  # one line

    def naming(self, field: str) -> "TrackerError":
        """This error, or where it names no field, the same error naming ``field`` (a config key
        that the file alone does not say)."""
        return self if self.field else type(self)(self.message, path=self.path, field=field)


class ConfigError(TrackerError):
    """A recording/solve config is malformed or inconsistent."""


class CalibrationError(TrackerError):
    """A calibration file is unreadable or lacks a key."""


class KeypointsError(TrackerError):
    """A keypoint file (OpenPose JSON, CSV labels) is unreadable or malformed."""


class MediaError(TrackerError):
    """A video or image folder cannot be read."""


class NothingTrackedError(TrackerError):
    """A run read its inputs but could not track a single frame (the outputs are still written)."""


class InputError(TrackerError):
    """Bad arrays handed to the core (shapes, NaN, non-unit rays, negative lengths)."""


def read_text(path, error: type[TrackerError], what: str = "file") -> str:
    """Read a UTF-8 text file (a BOM is dropped) or raise ``error`` naming the file.

    The one way the loaders read their files, so that a missing or unreadable file gives the
    same one-line message everywhere.
    """
    from pathlib import Path

    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(f"{what} not found", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read ({exc})", path=path) from None
