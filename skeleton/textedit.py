"""Changing some numbers of a text file and nothing else: every other byte stays as it was read.

`mocapfilter clean` of an AMC or BVH writes a copy in which only the elbow values differ: same
number formatting (``-2.43511e-015`` stays), same line endings, same trailing newline or none. So
it does not re-format the parsed data; it finds the text span of each elbow field in the file and
replaces that span alone, with the new value's ``repr`` (lossless), where the value changed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

_BLANK = r"[^\S\n]"  # whitespace within a line (what str.split() splits on, but not the newline)


def replace_spans(text: str, starts: np.ndarray, ends: np.ndarray, tokens: Sequence[str]) -> str:
    """``text`` with ``text[starts[i]:ends[i]]`` replaced by ``tokens[i]`` (spans sorted, disjoint)."""
    pieces: list[str] = []
    last = 0
    for a, b, token in zip(np.asarray(starts).tolist(), np.asarray(ends).tolist(), tokens,
                           strict=True):
        pieces += [text[last:a], token]
        last = b
    pieces.append(text[last:])
    return "".join(pieces)


def line_starts(text: str) -> np.ndarray:
    """Offset of the first character of every line (lines split at '\\n', as the readers do)."""
    breaks = [m.end() for m in re.finditer("\n", text)]
    return np.asarray([0, *breaks], dtype=np.int64)


def _tokens_pattern(columns: Sequence[int], lead: str = "") -> re.Pattern[str]:
    """A pattern matching from a line's start through the whitespace-separated tokens at the
    (increasing) ``columns``, each in its own group; ``lead`` must match before token 0."""
    parts = [rf"{_BLANK}*{lead}"]
    previous = -1
    for column in columns:
        skip = column - previous - 1
        parts.append(rf"(?:\S+{_BLANK}+){{{skip}}}(\S+)" if previous < 0 else
                     rf"{_BLANK}+(?:\S+{_BLANK}+){{{skip}}}(\S+)")
        previous = column
    return re.compile("".join(parts))


def line_token_spans(text: str, starts: np.ndarray, columns: Sequence[int]
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Spans ``(len(starts), len(columns))`` (start and end offsets in ``text``) of the
    whitespace-separated tokens at ``columns`` (0-based, increasing) of the lines that begin at
    ``starts``; raises ValueError if a line has fewer tokens."""
    pattern = _tokens_pattern(columns)
    begin = np.empty((len(starts), len(columns)), dtype=np.int64)
    end = np.empty_like(begin)
    for i, offset in enumerate(np.asarray(starts).tolist()):
        match = pattern.match(text, offset)
        if match is None:
            raise ValueError(f"line at offset {offset} has fewer than {max(columns) + 1} tokens")
        begin[i] = [match.start(g) for g in range(1, len(columns) + 1)]
        end[i] = [match.end(g) for g in range(1, len(columns) + 1)]
    return begin, end


def named_line_token_spans(text: str, name: str, column: int) -> tuple[np.ndarray, np.ndarray]:
    """Spans ``(k,)`` of token ``column`` (1 = the first after the name) of every line whose first
    token is ``name``, in file order (an AMC bone's lines, one per frame that lists the bone)."""
    pattern = re.compile(rf"^{_BLANK}*{re.escape(name)}{_BLANK}+(?:\S+{_BLANK}+){{{column - 1}}}"
                         r"(\S+)", re.MULTILINE)
    found = [(m.start(1), m.end(1)) for m in pattern.finditer(text)]
    spans = np.asarray(found, dtype=np.int64).reshape(-1, 2)
    return spans[:, 0], spans[:, 1]
