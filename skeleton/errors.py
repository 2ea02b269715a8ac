"""The one exception type for malformed motion-capture and angle-stream input."""

from __future__ import annotations

from pathlib import Path


class MocapFormatError(ValueError):
    """A file could not be parsed; the message names the file, the line and what was expected.

    ``path`` and ``line`` are kept as attributes so callers (the CLI, the daemon) can report them
    or decide what to keep; ``line`` is 1-based, or ``None`` when the problem is the file as a whole.
    Readers that stream records set ``partial`` to what they read before the bad line, so nothing
    already processed is lost.
    """

    def __init__(self, path: str | Path | None, line: int | None, message: str) -> None:
        self.path = str(path) if path is not None else "<text>"
        self.line = line
        self.reason = message
        self.partial: object | None = None  # what was read before the error, where a reader has it
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")
