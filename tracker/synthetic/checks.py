"""Argument checks shared by the synthetic specs and writers: finite numbers, positive values (``InputError``)."""

from __future__ import annotations

import math

from tracker.errors import InputError


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive(name: str, v) -> None:
    if not _is_number(v) or v <= 0:
        raise InputError(f"{name} must be a positive finite number, got {v!r}")
