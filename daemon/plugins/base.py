"""The plugin contract: what ``mocapfilter listen`` calls, and small helpers plugins share.

A plugin is a class. ``mocapfilter listen --plugin NAME`` builds it with the ``key=value`` options
of the command line as keyword arguments (strings: the plugin converts them), calls
:meth:`Plugin.start` once with what the daemon's control socket answers to ``info`` (``{}`` when
that is unknown), :meth:`Plugin.handle` once per message in arrival order, and :meth:`Plugin.close`
once at the end (Ctrl-C, the stream ending, or an error), so files written at close are written.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mocapfilter.daemon.protocol import TOPIC_CLEAN

log = logging.getLogger(__name__)


class PluginError(ValueError):
    """A plugin cannot be found or built (unknown name, bad option): a message for the user."""


class Plugin:
    """Base class of plugins; override :meth:`handle`, and :meth:`start`/:meth:`close` as needed."""

    name: str = ""  # what --plugin calls it; set by load_plugin when a subclass leaves it empty
    topics: tuple[str, ...] = (TOPIC_CLEAN,)  # topic prefixes the listener subscribes to for us

    def __init__(self, **options: Any) -> None:
        # Subclasses take their options as keyword parameters and pass the rest here, so that a
        # misspelt option is an error instead of being silently ignored.
        if options:
            raise PluginError(f"plugin {self.name or type(self).__name__!r} has no option(s) "
                              f"{', '.join(sorted(options))}")

    def start(self, info: dict[str, Any]) -> None:
        """Called once before the first message; ``info`` is the daemon's info reply or ``{}``."""

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        """Called once per message, e.g. ``("angles.clean", {"seq": 0, "left": {...}, ...})``."""
        raise NotImplementedError

    def close(self) -> None:
        """Called once at the end: flush and close files, write what was collected."""


def parse_options(items: Iterable[str]) -> dict[str, str]:
    """``["path=out.csv", "every=2"]`` -> ``{"path": "out.csv", "every": "2"}`` (values stay strings)."""
    options: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise PluginError(f"plugin option {item!r} is not key=value (e.g. path=out.csv)")
        if key in options:
            raise PluginError(f"plugin option {key!r} given twice")
        options[key] = value
    return options


def int_option(name: str, value: Any, minimum: int | None = None) -> int:
    """An option as an int, with an error naming the option (command-line values are strings)."""
    try:
        number = int(value)
    except (TypeError, ValueError):
        raise PluginError(f"option {name}={value!r} must be an integer") from None
    if minimum is not None and number < minimum:
        raise PluginError(f"option {name}={value!r} must be at least {minimum}")
    return number


def float_option(name: str, value: Any) -> float | None:
    """An optional positive number (``None`` or ``""`` stays None)."""
    if value is None or value == "":
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise PluginError(f"option {name}={value!r} must be a number") from None
    if not number > 0 or not math.isfinite(number):
        raise PluginError(f"option {name}={value!r} must be a positive number")
    return number


def topics_option(value: Any, default: tuple[str, ...]) -> tuple[str, ...]:
    """``"angles.raw,event"`` -> ``("angles.raw", "event")``; empty keeps ``default``."""
    if value is None or value == "":
        return default
    items = value.split(",") if isinstance(value, str) else list(value)
    return tuple(t.strip() for t in items if t.strip()) or default


def numbered(path: Path, take: int) -> Path:
    """The file of the ``take``-th session a plugin sees: ``path`` itself for the first, then
    ``STEM-2.SUFFIX``, ``STEM-3.SUFFIX``, ... (a restarted daemon never splices into a file)."""
    return path if take <= 1 else path.with_name(f"{path.stem}-{take}{path.suffix}")


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


class CleanTake:
    """The ``angles.clean`` frames of a session kept by seq, for plugins that write at close.

    A frame seen twice keeps its latest values; seq numbers
    never received (lost, or before we joined) are missing (NaN) in :meth:`arrays`.
    """

    def __init__(self) -> None:
        self._rows: dict[int, tuple[float, float, float, float, float]] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, payload: dict[str, Any]) -> None:
        left, right = payload["left"], payload["right"]
        self._rows[int(payload["seq"])] = (float(payload["capture_time"]), _num(left["angle"]),
                                           _num(right["angle"]), _num(left.get("raw")),
                                           _num(right.get("raw")))

    def received(self) -> dict[str, np.ndarray]:
        """The received frames in seq order: ``seq``, ``time``, ``left``, ``right``, ``raw_left``,
        ``raw_right``, each ``(k,)``."""
        seqs = sorted(self._rows)
        data = np.array([self._rows[s] for s in seqs], dtype=float).reshape(-1, 5)
        return {"seq": np.asarray(seqs, dtype=np.int64), "time": data[:, 0], "left": data[:, 1],
                "right": data[:, 2], "raw_left": data[:, 3], "raw_right": data[:, 4]}

    def cleaned(self, n: int) -> np.ndarray:
        """Cleaned ``(n, 2)`` (left, right) for seq ``0 .. n-1``; NaN where not received."""
        out = np.full((n, 2), np.nan)
        for seq, row in self._rows.items():
            if 0 <= seq < n:
                out[seq] = row[1:3]
        return out

    def at_source_frames(self, values: np.ndarray, fps: float) -> np.ndarray:
        """Cleaned ``(n, 2)`` at the ``n`` frames of the source at ``fps`` whose elbows are
        ``values`` ``(n, 2)`` (NaN = missing), as ``mocapfilter clean`` maps a 30-fps cleaning back:
        seq ``k`` is the source's 30-fps grid frame ``k`` (the daemon's grid starts at its first
        frame), and the correction it made (cleaned - raw there) is added to the source's own
        values at their frames (a missing one takes the cleaned curve). NaN where no cleaned frame
        covers a frame, so a writer keeps the source's value there."""
        from mocapfilter.models.cleanfile import correction_back
        from mocapfilter.skeleton.resample import PIPELINE_FPS, resample

        grid = resample(values, fps, PIPELINE_FPS)
        return correction_back(values, fps, grid, self.cleaned(len(grid)))


class TakePlugin(Plugin):
    """A plugin that keeps the session's cleaned frames and writes one file at close.

    Subclasses set ``self.path`` and implement :meth:`write`; with no frame received nothing is
    written (and the log says so), so a listener started too late never clobbers a file. A
    restarted daemon (a new ``session`` id) starts a new take: the one so far is written, the
    next goes to :func:`numbered` ``(path, 2)``, and so on.
    """

    path: Any = None

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.take = CleanTake()
        self.takes = 1
        self._session: str | None = None
        self._first_path: Any = None

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic != TOPIC_CLEAN:
            return
        session = payload.get("session")
        if session is not None and session != self._session:
            if self._session is not None and len(self.take):
                self._next_take(session)
            self._session = session
        self.take.add(payload)

    def _next_take(self, session: str) -> None:
        self.write()
        self._first_path = self._first_path or Path(self.path)
        self.takes += 1
        self.path = numbered(self._first_path, self.takes)
        log.warning("%s plugin: the daemon restarted (session %s): this take goes to %s",
                    self.name, session, self.path)
        self.take = CleanTake()

    def close(self) -> None:
        if not len(self.take):
            log.warning("%s plugin: no cleaned frames received, %s not written", self.name, self.path)
            return
        self.write()

    def write(self) -> None:
        raise NotImplementedError
