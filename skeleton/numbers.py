"""Strict number parsing shared by every text reader: finite floats only, errors that name the line."""

from __future__ import annotations

import math
import re
from pathlib import Path

from mocapfilter.skeleton.errors import MocapFormatError

# What a number may look like in ASF/AMC/BVH/CSV: no '_' separators, no hex, no nan, and ASCII
# digits only (Python's float() and \d would also take e.g. Arabic-Indic digits).
NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)


def parse_float(token: str, path: str | Path | None, line: int | None, what: str,
                allow_inf: bool = False) -> float:
    """Parse one token as a finite float (``inf`` allowed only where the format has it, e.g. limits)."""
    if NUMBER_RE.fullmatch(token):
        value = float(token)
        if not math.isfinite(value):  # e.g. '1e999': a corrupted token, not a number
            raise MocapFormatError(path, line, f"{what}: {token!r} overflows to infinity")
        return value
    if allow_inf and token.lower().lstrip("+-") in ("inf", "infinity"):
        return float(token)
    shown = token if len(token) <= 40 else token[:37] + "..."
    raise MocapFormatError(path, line, f"expected a number for {what}, got {shown!r}")


def parse_floats(tokens: list[str], path: str | Path | None, line: int | None, what: str,
                 count: int | None = None) -> list[float]:
    """Parse several tokens; with ``count``, the number of tokens must match exactly."""
    if count is not None and len(tokens) != count:
        raise MocapFormatError(path, line, f"expected {count} value(s) for {what}, got {len(tokens)}")
    return [parse_float(t, path, line, what) for t in tokens]


def parse_int(token: str, path: str | Path | None, line: int | None, what: str) -> int:
    """Parse one token as an integer."""
    if re.fullmatch(r"[+-]?\d+", token, re.ASCII) and len(token) <= 4000:  # int()'s own limit
        return int(token)
    raise MocapFormatError(path, line, f"expected an integer for {what}, got {token[:40]!r}")
