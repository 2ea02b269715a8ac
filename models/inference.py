"""Run a trained cleaning model (its ONNX networks through models/kernel.py): batch cleaning.

A model is a folder holding ``gap.onnx`` and ``noise.onnx`` (plus its model card). The ONNX metadata
says which input layout the gap stage wants; :func:`gap_inputs` builds it from the raw stream, and
the same functions feed the streaming cleaner, so batch and live output agree.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort
from threadpoolctl import ThreadpoolController

from mocapfilter.models import kalman
from mocapfilter.models.kernel import DTYPE, Kernel, KernelError
from mocapfilter.models.noise import LEVEL_REACH, SPIKE_DELAY, level_after, measured_levels
from mocapfilter.models.windows import (
    BRIDGE_HISTORY,
    BRIDGE_SLOPE,
    GAP_LOOKAHEAD,
    LATENCY,
    NEUTRAL_ANGLE,
    NOISE_HALF,
    PAPER_OFFSETS,
    PAPER_STRIDE,
    PAPER_TAPS,
    LiveWindow,
    StreamWindows,
    bridge_gaps,
    curve_sizes,
    masked_offsets,
    masked_windows,
    noise_windows,
    noise_windows_at,
    paper_gap_inputs,
    prev_next_valid,
    reach,
)

MODELS_DIR = Path(__file__).resolve().parent / "trained"
DEFAULT_MODEL = "default"
FLEXION_RANGE = (0.0, 180.0)  # deg: an elbow cannot bend past straight or fold through itself
_BATCH = 16384  # rows per kernel call: amortises numpy's per-call cost, stays in cache
# a live window's flat (frame, channel) block -> the paper gap net's two rows: each elbow's taps
# (every PAPER_STRIDE-th frame), then the other's
_PAPER_TAPS = np.arange(PAPER_TAPS) * PAPER_STRIDE * 4
_PAPER_ROWS = np.stack([np.concatenate([_PAPER_TAPS, _PAPER_TAPS + 1]),
                        np.concatenate([_PAPER_TAPS + 1, _PAPER_TAPS])])
# Above this many rows, windows for every frame (sliding views) and then a selection beat the
# per-row gathers (measured: 2x at 2,048 rows of a 2,100-frame history, equal at 256).
_CHUNK_FRAMES = 4096  # batch cleaning computes the gap stage this many frames at a time
_ROWS_VIA_ALL = 512
_TAKE_CHUNK = 65536  # batch cleaning cleans a long take this many frames at a time, ...
# ... each from a slice with this many frames of margin before and after it: more than any step
# reaches (levels LEVEL_REACH + 3 and the row levels' GAP_LOOKAHEAD, despiking SPIKE_DELAY,
# windows reach + lookahead, the noise stage NOISE_HALF, bridges LATENCY + BRIDGE_HISTORY)
_TAKE_BACK = LEVEL_REACH + 3 + SPIKE_DELAY + 2 * LATENCY + 128 + NOISE_HALF + BRIDGE_HISTORY
_TAKE_AHEAD = 2 * LATENCY + 2 * SPIKE_DELAY + BRIDGE_SLOPE + NOISE_HALF + GAP_LOOKAHEAD


def kalman_gap(missing: np.ndarray) -> np.ndarray:
    """``(n, 2)``: the missing samples in a gap of at most kalman.SHORT_GAP frames after a seen
    sample (a gap at the end of the stream counts to there), which a model with the Kalman
    smoother estimates with it too (the despiked spikes, mostly; seventh round: 3 % less error at
    2 deg than the networks' fill)."""
    out = np.zeros(missing.shape, dtype=bool)
    for k in range(missing.shape[1]):
        prev, nxt = prev_next_valid(~missing[:, k])
        out[:, k] = missing[:, k] & (prev >= 0) & (nxt - prev - 1 <= kalman.SHORT_GAP)
    return out


def network_samples(missing: np.ndarray, smoothed: bool) -> np.ndarray:
    """``(n, 2)``: the samples whose noise-network output a model with the noise gate uses:
    the missing ones (``missing``, of the stages' stream), less, with the Kalman smoother
    (``smoothed``), those it estimates (:func:`kalman_gap`)."""
    return missing & ~kalman_gap(missing) if smoothed else missing


def noise_gated(estimate: np.ndarray, networks: np.ndarray,
                run: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The noise gate's output ``(n, 2)``: the noise network's value ``run(rows)`` (``(len(rows),
    2)``, for the frames ``rows`` with a sample in ``networks``) at each such sample, every other
    sample its ``estimate``, clipped as run_noise clips; batch and the streaming cleaner's blocks
    assemble it here, so they cannot drift apart."""
    cleaned = np.clip(estimate, *FLEXION_RANGE)
    rows = np.flatnonzero(networks.any(axis=1))
    if len(rows):
        cleaned[rows] = np.where(networks[rows], run(rows), cleaned[rows])
    return cleaned


def network_frames(stream: np.ndarray) -> np.ndarray:
    """``(n,)``: the frames of the stages' stream ``(n, 2)`` at which a model whose networks
    only fill (:attr:`CleaningModel.fills_only`) needs the noise network's output."""
    return network_samples(np.isnan(stream), True).any(axis=1)


def near(frames: np.ndarray, half: int) -> np.ndarray:
    """``(n,)``: the frames within ``half`` frames of one of ``frames`` (bool ``(n,)``): the
    gap-stage rows whose outputs the noise windows of those frames read."""
    count = np.concatenate([[0], np.cumsum(frames, dtype=np.int64)])
    i = np.arange(len(frames))
    return count[np.minimum(i + half + 1, len(frames))] > count[np.maximum(i - half, 0)]


class ModelError(ValueError):
    """A model name or folder that cannot be used; the message says which and why."""


def available_models(root: Path = MODELS_DIR) -> list[str]:
    """Names of the shipped models (folders with both ONNX files)."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir()
                  if (p / "gap.onnx").is_file() and (p / "noise.onnx").is_file())


@dataclass
class Stage:
    """One network of a model, run by :class:`~mocapfilter.models.kernel.Kernel` (numpy, float32,
    the graph read from its ONNX file): blocks of rows for batches, one row for the live path.
    ``takes_level``: the network has a second input, each arm's measured jitter level (deg,
    ``(batch, 2)``)."""

    kernel: Kernel

    @classmethod
    def load(cls, path: Path) -> Stage:
        try:
            return cls(Kernel(path))
        except KernelError as error:
            raise ModelError(str(error)) from None

    @property
    def takes_level(self) -> bool:
        return self.kernel.takes_level

    def run(self, x: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
        """The outputs (float64) for the rows ``x`` (and their levels), _BATCH rows at a time."""
        if self.takes_level and level is None:
            raise ValueError("this network needs the measured jitter levels")
        with np.errstate(all="ignore"), one_blas_thread(len(x)):  # as onnxruntime: log(0) =
            # -inf, inf - inf = NaN, quietly
            out = None
            for s in range(0, max(len(x), 1), _BATCH):
                y = self.kernel(x[s:s + _BATCH], None if level is None else level[s:s + _BATCH])
                if out is None:
                    out = np.empty((len(x), *y.shape[1:]))
                out[s:s + len(y)] = y
            return out

    def run_row(self, x: np.ndarray | list[float], level: tuple[float, float] | None) -> list[float]:
        """One row (the live path): ``x`` one row of the input as the kernel's row takes it."""
        if self.takes_level:
            return self.kernel.row(x, level)
        return self.kernel.row(x)


def _session(path: Path, threads: int) -> ort.InferenceSession:
    """An onnxruntime session: for the whole-take offline model (models/offline.py), whose
    convolutions the kernel does not run, and the benchmarks' reference."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # no busy-wait
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


_BLAS = ThreadpoolController()
_THREADED_ROWS = 256  # from this many rows on, the BLAS would start its second thread


def one_blas_thread(rows: int) -> contextlib.AbstractContextManager:
    """One BLAS thread for a block of ``rows`` rows: measured on the shared 2-core machine, the
    BLAS's second thread made the kernel's matrix products 2-4x slower (it waits on a busy core),
    as onnxruntime's second thread did; the live path's one-row products never start it."""
    if rows < _THREADED_ROWS:
        return contextlib.nullcontext()
    return _BLAS.limit(limits=1, user_api="blas")


def _glibc() -> ctypes.CDLL | None:
    """The C library when it is glibc (its mallopt), else None."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") else None


_LIBC = _glibc()
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_HEAP_BLOCK = 32 * 1024 * 1024  # bytes: blocks up to this size come from the heap (glibc's most)
_HEAP_KEPT = 2 * _HEAP_BLOCK  # bytes of freed heap kept before glibc trims it


def kept_heap() -> None:
    """Batch cleaning's numpy temporaries (blocks of windows, products, tanh buffers: 0.5-3 MB,
    hundreds per chunk) reuse the heap's freed pages. glibc's own heuristic maps a block that
    large afresh until a block of that size has been freed, and trims the heap above twice that,
    so the kernel zeroed the same pages again and again on first touch: measured, a fifth of the
    default model's batch time (docs/benchmarks.md). This sets glibc at once to the state its
    heuristic reaches by itself after freeing a 32-MB block (blocks up to 32 MB from the heap, at
    most 64 MB of freed heap kept), for the process, as its heuristic would; elsewhere than glibc
    it does nothing. A process-wide setting, so the library never makes it by itself: the
    ``mocapfilter clean`` command (its own process) and the benchmarks call this once; a program
    that cleans many long takes with the library may call it too."""
    if _LIBC is not None:
        _LIBC.mallopt(_M_MMAP_THRESHOLD, _HEAP_BLOCK)
        _LIBC.mallopt(_M_TRIM_THRESHOLD, _HEAP_KEPT)


@dataclass
class CleaningModel:
    """The two ONNX stages of one model and the layout their inputs take.

    A model may measure each arm's jitter level from the stream (``models/noise.py``) and give it
    to its networks (``Stage.takes_level``), and may reject outlier spikes first (``despike``):
    then every stage works on the despiked stream, whose frames are final SPIKE_DELAY frames
    after they arrive, so the gap stage sees that many frames less ahead of it and the latency
    stays LATENCY. The level a gap-stage row v gets is the one measured after raw frame v +
    GAP_LOOKAHEAD (the newest it can know; the last frame's at the end of the stream), and the
    noise stage's row u gets gap row u's. With ``kalman_q`` (and the noise gate), a sample seen
    in the despiked stream is output as the fixed-lag Kalman smoother's estimate
    (models/kalman.py): the despiked stream with each sample's variance its arm's level after
    raw frame k + SPIKE_DELAY, squared, smoothed with the :attr:`smoother_lag` frames after it
    (the whole latency). The networks then only fill what is missing.

    Where nothing can be estimated, the output is NaN, never a constant: a frame at which
    neither arm has a sample within the gap stage's reach (a masked model's window has no known
    tap of either arm and holds nothing; one arm in view is enough, the other comes from it).
    """

    name: str
    kind: str  # "paper" (interpolated strided windows, one elbow per row) or "masked"
    past: int  # masked: frames of history in a gap window
    gap: Stage
    noise: Stage
    folder: Path
    bridge: int = 0  # > 0: a missing sample whose gap ends within this many frames is output on
    # a straight line to the gap's end (windows.bridge_gaps), whatever the networks say
    curve: tuple[float, ...] = ()  # the bridges' damping per gap-length bin: curves, not lines
    despike: bool = False  # outlier spikes become missing samples before the gap stage
    noise_gate: bool = False  # the noise stage cleans only samples missing in the stages' stream;
    # a seen one keeps its gap-stage output (which already smoothed it, by the level) ...
    kalman_q: float = 0.0  # ... or, when > 0, the level-driven fixed-lag Kalman smoother's
    # (models/kalman.py: this white-acceleration density, each sample's variance its level^2)

    @property
    def delay(self) -> int:
        """Frames the despiking holds a raw frame back (0 without it)."""
        return SPIKE_DELAY if self.despike else 0

    @property
    def lookahead(self) -> int:
        """Frames of the (despiked) stream after a gap-stage row that its window sees."""
        return GAP_LOOKAHEAD - self.delay

    @property
    def measures(self) -> bool:
        """Whether the model measures the jitter levels (for its networks or the despiking)."""
        return self.despike or self.gap.takes_level or self.noise.takes_level

    @property
    def fills_only(self) -> bool:
        """Whether the networks only fill what is missing (the Kalman smoother estimates every
        seen sample, and the short gaps after one): then a gap-stage row is needed only within
        NOISE_HALF frames of a frame that needs the noise network (:func:`network_frames`), and
        the others are not computed at all (issue 14: on a take with few long gaps the networks
        are most of the cost, and their outputs there would be thrown away)."""
        return bool(self.kalman_q) and self.noise_gate and self.kind != "paper"

    @property
    def smoother_lag(self) -> int:
        """Frames of the stages' stream after a seen sample that its Kalman estimate sees: all
        of the latency after despiking (:attr:`lookahead` + the noise stage's NOISE_HALF)."""
        return self.lookahead + NOISE_HALF

    def prepared(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(n, 2)`` raw -> the stream the stages see (despiked or as it is), each gap-stage
        row's level ``(n, 2)`` and the level after every raw frame (both None when the model
        measures none)."""
        if not self.measures:
            return raw, None, None
        stream, level = measured_levels(raw, self.despike)
        return stream, level_after(level, GAP_LOOKAHEAD), level

    def smoother_variances(self, level: np.ndarray) -> np.ndarray:
        """``(n, 2)`` measurement variances of the stages' stream frames: frame k's is its arm's
        level after raw frame k + :attr:`delay` (when its despiking decision is made) squared."""
        return np.square(np.maximum(level_after(level, self.delay), kalman.MIN_LEVEL))

    def smoothed(self, stream: np.ndarray, variances: np.ndarray, first: int, count: int,
                 carry: tuple[kalman.State, kalman.State] | None
                 ) -> tuple[np.ndarray, tuple[kalman.State, kalman.State] | None]:
        """:func:`kalman.estimates` with this model's q, lag and frame step."""
        return kalman.estimates(stream, variances, self.kalman_q, kalman.STEP_S, self.smoother_lag, first,
                                count, carry)

    def bridged(self, raw: np.ndarray, cleaned: np.ndarray, level: np.ndarray | None = None
                ) -> np.ndarray:
        """``cleaned`` (every frame of ``raw``) with the bridged gaps drawn in (windows.bridge_gaps;
        ``level``: each frame's gap-stage level, for damping factors per level)."""
        if not self.bridge:
            return cleaned
        return bridge_gaps(raw, cleaned, FLEXION_RANGE, self.bridge, self.curve, level)

    def gap_inputs(self, raw: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Gap-stage input rows for frames ``rows`` (default: all) of ``raw`` ``(n, 2)``."""
        if rows is not None and len(rows) > _ROWS_VIA_ALL:  # the same values, computed faster
            rows = np.asarray(rows)
            if len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows))):
                rows = slice(int(rows[0]), int(rows[0]) + len(rows))  # consecutive: a view
            if self.kind == "paper":
                return paper_gap_inputs(raw)[:, rows].reshape(-1, 18)
            return masked_windows(raw, self.past, self.lookahead, dtype=DTYPE)[rows]
        if self.kind == "paper":
            return paper_gap_inputs(raw, rows).reshape(-1, 18)  # left rows, then right rows
        return masked_windows(raw, self.past, self.lookahead, rows=rows, dtype=DTYPE)

    @property
    def reach(self) -> int:
        """Frames of history before an output frame that its gap-stage input depends on."""
        return reach(PAPER_OFFSETS if self.kind == "paper" else masked_offsets(self.past))

    def unseen(self, inputs: np.ndarray) -> np.ndarray:
        """``(n,)``: the gap-stage rows ``inputs`` where neither arm has a known tap and both
        windows hold nothing (read NEUTRAL_ANGLE): nothing to estimate (paper models: none)."""
        if self.kind == "paper":
            return np.zeros(len(inputs) // 2, dtype=bool)
        centre = inputs[:, self.past, :2] == NEUTRAL_ANGLE
        rows = np.flatnonzero(centre[:, 0] & centre[:, 1])  # few: checked in full
        out = np.zeros(len(inputs), dtype=bool)
        out[rows] = (inputs[rows, :, 2:] == 1.0).all(axis=(1, 2))
        return out

    def run_gap(self, inputs: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
        """Gap-stage outputs ``(n, 2)`` for the rows of :meth:`gap_inputs` (and their levels)."""
        if self.kind == "paper":
            return self.gap.run(inputs).reshape(2, -1).T
        return self.gap.run(inputs, level)

    def run_noise(self, gap_out: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
        """Cleaned ``(m, 2)`` for windows ``(m, 9, 2)`` of gap outputs, within FLEXION_RANGE."""
        if self.kind == "paper":
            rows = np.concatenate([gap_out[:, :, 0], gap_out[:, :, 1]], dtype=DTYPE)  # (2m, 9)
            out = self.noise.run(rows).reshape(2, -1).T
        else:
            out = self.noise.run(gap_out, level)
        return np.clip(out, *FLEXION_RANGE)

    def live_window(self) -> LiveWindow:
        """The live path's window state for :meth:`gap_row` (one per stream)."""
        offsets = PAPER_OFFSETS if self.kind == "paper" else masked_offsets(self.past,
                                                                            self.lookahead)
        return LiveWindow(tuple(int(o) for o in offsets), self.lookahead)

    def gap_row(self, window: LiveWindow, cols: tuple[list[float], list[float]], col_start: int,
                v: int, level: tuple[float, float] | None = None) -> tuple[float, float, bool]:
        """The gap stage for the one frame ``v`` of the (despiked) history ``cols`` (both arms as
        plain lists, NaN = missing, item 0 is frame col_start, the last item the newest frame)
        and its level: the values of ``run_gap(gap_inputs(raw, rows=[v]), level)`` (the same
        window, kept up to date by ``window`` (:meth:`live_window`); the same network, through the
        kernel's row function: equal to float32 rounding, within KERNEL_TOLERANCE) and of
        ``unseen``, without numpy's per-call overhead on one row. The live path: one call per
        frame (the streaming cleaner skips the rows no noise window reads, for a
        :attr:`fills_only` model: the next row that runs makes its window anew, cheaper than
        keeping it up to date through the rows between)."""
        rows = window.rows(cols, col_start, v)
        if self.kind == "paper":  # both elbows: two rows of one block
            out = self.gap.kernel.block(rows.reshape(-1)[_PAPER_ROWS])  # (2, 1), float32 in
            return float(out[0, 0]), float(out[1, 0]), False
        a, b = self.gap.run_row(rows.reshape(1, -1, 4), level)
        return a, b, window.unseen(v)

    def noise_row(self, left: list[float], right: list[float],
                  level: tuple[float, float] | None = None) -> tuple[float, float]:
        """``run_noise`` for one window: the 9 gap outputs of each elbow as plain lists (and the
        level of the centre row); the cleaned (left, right) within FLEXION_RANGE (clipped as
        ``np.clip`` does, NaN kept)."""
        if self.kind == "paper":
            out = self.noise.kernel.block(np.array((left, right), dtype=DTYPE))  # (2, 1)
            a, b = float(out[0, 0]), float(out[1, 0])
        else:  # the row as (tap, arm) pairs, flat
            a, b = self.noise.run_row([x for pair in zip(left, right, strict=True) for x in pair],
                                      level)
        lo, hi = FLEXION_RANGE
        return (lo if a < lo else hi if a > hi else a), (lo if b < lo else hi if b > hi else b)

    def stream_windows(self, raw: np.ndarray) -> StreamWindows:
        """The gap stage's windows of every frame of the (despiked) ``raw``, to be made a block of
        frames at a time (the same values as :meth:`gap_inputs`, in the kernel's float32)."""
        if self.kind == "paper":
            return StreamWindows(raw, PAPER_OFFSETS, GAP_LOOKAHEAD, DTYPE)
        return StreamWindows(raw, masked_offsets(self.past, self.lookahead), self.lookahead, DTYPE)

    def gap_outputs(self, raw: np.ndarray, level: np.ndarray | None = None,
                    needed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gap-stage outputs ``(n, 2)`` of every frame of the (despiked) ``raw`` with its rows'
        levels, and where nothing is seen (:meth:`unseen`), _CHUNK_FRAMES frames at a time: their
        windows are made from :meth:`stream_windows` (one pass over the stream for all chunks),
        so they stay in the cache instead of a 300-MB array for a 200,000-frame take.
        ``needed`` ``(n,)`` (masked models): only those rows are computed; the others read NaN
        and not unseen (a row no noise window needs has both arms estimated by the smoother)."""
        n = len(raw)
        windows = self.stream_windows(raw)
        if needed is not None:
            gap, unseen = np.full((n, 2), np.nan), np.zeros(n, dtype=bool)
        else:
            gap, unseen = np.empty((n, 2)), np.empty(n, dtype=bool)
        for a in range(0, n, _CHUNK_FRAMES):
            b = min(a + _CHUNK_FRAMES, n)
            if needed is not None:
                rows = a + np.flatnonzero(needed[a:b])
                if len(rows):
                    inputs = windows.masked_rows(rows)
                    gap[rows] = self.run_gap(inputs, None if level is None else level[rows])
                    unseen[rows] = self.unseen(inputs)
                continue
            inputs = windows.paper(a, b).reshape(-1, 18) if self.kind == "paper" else \
                windows.masked(a, b)
            gap[a:b] = self.run_gap(inputs, None if level is None else level[a:b])
            unseen[a:b] = self.unseen(inputs)
        return gap, unseen

    def clean(self, raw: np.ndarray) -> np.ndarray:
        """Cleaned ``(n, 2)`` elbows for a whole take ``(n, 2)`` of raw angles (NaN = missing;
        NaN out where nothing can be estimated, see the class).

        A take longer than _TAKE_CHUNK frames is cleaned a chunk at a time, each from its own
        slice of ``raw`` with _TAKE_BACK frames before it and _TAKE_AHEAD after: every step (the
        levels, the despiking, the windows, both stages and the bridges) depends only on frames
        within those margins, so the values are those of one pass (tested), and memory stays
        flat in the take's length: the output and one chunk's work."""
        return self._cleaned(raw)

    def clean_and_estimates(self, raw: np.ndarray
                            ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`clean` and :meth:`seen_estimates` of one take in one pass (the same values:
        the Kalman estimate is the one clean outputs at a seen sample), for a caller that needs
        both (the offline model, for an arm never seen)."""
        if not (self.kalman_q and self.noise_gate):
            raise ValueError(f"model {self.name!r} has no Kalman smoother behind a noise gate")
        n = len(raw)
        estimates = (np.empty((n, 2)), np.zeros((n, 2), dtype=bool), np.empty((n, 2), np.float32))
        out = self._cleaned(raw, estimates)
        np.clip(estimates[0], *FLEXION_RANGE, out=estimates[0])
        return out, estimates

    def _cleaned(self, raw: np.ndarray, estimates: tuple[np.ndarray, ...] | None = None
                 ) -> np.ndarray:
        """:meth:`clean`, chunked; ``estimates``: arrays :meth:`seen_estimates` fills, filled too."""
        raw = infinite_missing(np.asarray(raw, dtype=np.float64).reshape(-1, 2))
        n = len(raw)
        if n <= _TAKE_CHUNK:
            return self._clean(raw, 0, n, None, estimates)[0]
        out = np.empty((n, 2))
        carry = None  # the Kalman smoother's states after the last chunk (it has no margin)
        for a, b, lo, hi in _take_chunks(n):
            part, carry = self._clean(raw[lo:hi], a - lo, b - a, carry,
                                      None if estimates is None else tuple(e[a:b] for e in estimates))
            out[a:b] = part
        return out

    def seen_estimates(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Kalman smoother's estimate ``(n, 2)`` of a whole take ``(n, 2)`` (NaN = missing), as
        :meth:`clean` gives it at a seen sample; ``(n, 2)`` bool: the samples seen after the
        despiking (where :meth:`clean` outputs that estimate); and ``(n, 2)`` float32 the jitter
        level (deg) the smoother took for each sample. The whole-take offline model averages its own
        estimate of the seen samples with this one (models/offline.py). Chunked as
        :meth:`clean`: the values of one pass, memory flat in the take's length."""
        if not self.kalman_q:
            raise ValueError(f"model {self.name!r} has no Kalman smoother (no mocapfilter.kalman_q)")
        raw = infinite_missing(np.asarray(raw, dtype=np.float64).reshape(-1, 2))
        n = len(raw)
        estimate, seen = np.empty((n, 2)), np.zeros((n, 2), dtype=bool)
        level = np.empty((n, 2), dtype=np.float32)  # (a long take: 8 bytes a frame, not 16)
        carry = None
        for a, b, lo, hi in _take_chunks(n):
            stream, _, after = self.prepared(raw[lo:hi])
            if after is None:  # a model with a Kalman smoother measures levels (load_model)
                raise ValueError(f"model {self.name!r} measures no jitter levels")
            variances = self.smoother_variances(after)
            estimate[a:b], carry = self.smoothed(stream, variances, a - lo, b - a, carry)
            seen[a:b] = np.isfinite(stream[a - lo:b - lo])
            level[a:b] = np.sqrt(variances[a - lo:b - lo])
        return np.clip(estimate, *FLEXION_RANGE, out=estimate), seen, level

    def _clean(self, raw: np.ndarray, first: int, count: int,
               carry: tuple[kalman.State, kalman.State] | None,
               estimates: tuple[np.ndarray, ...] | None = None
               ) -> tuple[np.ndarray, tuple[kalman.State, kalman.State] | None]:
        """:meth:`clean` of frames first .. first + count - 1 of a slice, in one pass (and the
        Kalman smoother's states after them, continued from ``carry``); ``estimates``: the
        ``(count, 2)`` arrays of :meth:`clean_and_estimates` for those frames, filled in."""
        if len(raw) == 0:
            return np.zeros((0, 2)), carry
        stream, level, after = self.prepared(raw)
        if self.noise_gate:  # as the live path: the network only for frames with a missing sample
            networks = network_samples(np.isnan(stream), bool(self.kalman_q))
            gap, unseen = self.gap_outputs(stream, level, near(networks.any(axis=1), NOISE_HALF)
                                           if self.fills_only else None)
            seen_value = gap
            if self.kalman_q and after is not None:  # a seen sample: the Kalman estimate
                variances = self.smoother_variances(after)
                estimate, carry = self.smoothed(stream, variances, first, count, carry)
                seen_value = gap.copy()
                seen_value[first:first + count] = estimate
                if estimates is not None:  # as seen_estimates makes them
                    estimates[0][:] = estimate
                    estimates[1][:] = np.isfinite(stream[first:first + count])
                    estimates[2][:] = np.sqrt(variances[first:first + count])
            cleaned = noise_gated(seen_value, networks, lambda rows: self.run_noise(
                noise_windows_at(gap, rows, DTYPE), None if level is None else level[rows]))
        else:
            gap, unseen = self.gap_outputs(stream, level)
            cleaned = self.run_noise(noise_windows(gap, DTYPE), level)
        out = self.bridged(stream, cleaned, level)
        out[unseen] = np.nan
        return out[first:first + count], carry


def infinite_missing(values: np.ndarray) -> np.ndarray:
    """``values`` with +-inf made missing (NaN): an infinite value is no measurement (every
    cleaner, live and batch, reads it so; the array itself where there is none)."""
    return np.where(np.isfinite(values), values, np.nan) if np.isinf(values).any() else values


def _take_chunks(n: int) -> list[tuple[int, int, int, int]]:
    """``(a, b, lo, hi)`` per chunk of a take of ``n`` frames: frames a .. b-1 are cleaned from
    the slice lo .. hi-1, with the margins every stage needs (CleaningModel.clean)."""
    return [(a, min(a + _TAKE_CHUNK, n), max(0, a - _TAKE_BACK), min(n, a + _TAKE_CHUNK + _TAKE_AHEAD))
            for a in range(0, n, _TAKE_CHUNK)]


def load_model(name_or_path: str | Path = DEFAULT_MODEL, root: Path = MODELS_DIR) -> CleaningModel:
    """A shipped model by name (``default``, ``paper``) or a model folder by path; ``offline`` (or a
    folder with ``offline.onnx``) is the whole-take model for recorded files (models/offline.py)."""
    folder = Path(name_or_path)
    if str(name_or_path) == "offline" or (folder / "offline.onnx").is_file():  # whole takes only
        from mocapfilter.models.offline import load_offline
        offline = folder if (folder / "offline.onnx").is_file() else root / "offline"
        return load_offline(offline)  # type: ignore[return-value]  # .clean(raw) as CleaningModel
    if not (folder / "gap.onnx").is_file():
        folder = root / str(name_or_path)
    if not (folder / "gap.onnx").is_file() or not (folder / "noise.onnx").is_file():
        known = ", ".join(available_models(root)) or "none"
        raise ModelError(f"no model {str(name_or_path)!r}: expected a folder with gap.onnx and "
                         f"noise.onnx (shipped models: {known})")
    gap = Stage.load(folder / "gap.onnx")
    meta = gap.kernel.metadata
    try:
        kind, past = meta["mocapfilter.kind"], int(meta.get("mocapfilter.past", "0"))
    except (KeyError, ValueError):
        raise ModelError(f"{folder / 'gap.onnx'}: missing mocapfilter metadata "
                         f"(got {json.dumps(meta)})") from None
    try:
        bridge = int(meta.get("mocapfilter.bridge", "0"))
    except ValueError:
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.bridge is not a frame count "
                         f"(got {meta['mocapfilter.bridge']!r})") from None
    despiked = meta.get("mocapfilter.despike", "0") == "1"
    limit = LATENCY - (SPIKE_DELAY if despiked else 0)
    if not 0 <= bridge <= limit:
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.bridge {bridge} is outside 0..{limit}"
                         " (the cleaner's latency after despiking)")
    try:
        kalman_q = kalman.check_q(float(meta["mocapfilter.kalman_q"])) \
            if "mocapfilter.kalman_q" in meta else 0.0
    except ValueError:
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.kalman_q must be a positive number"
                         f" (got {meta['mocapfilter.kalman_q']!r})") from None
    gate = meta.get("mocapfilter.noise_gate", "0") == "1"
    if kalman_q and not (gate and despiked):
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.kalman_q needs the noise gate and "
                         "the despiking (it estimates the seen samples of the despiked stream)")
    return CleaningModel(meta.get("mocapfilter.name", folder.name), kind, past, gap,
                         Stage.load(folder / "noise.onnx"), folder, bridge, _curve(folder, meta),
                         despiked, gate, kalman_q)


def _curve(folder: Path, meta: dict[str, str]) -> tuple[float, ...]:
    """The bridges' damping factors from the ONNX metadata (none: straight bridges)."""
    text = meta.get("mocapfilter.bridge_curve", "")
    if not text:
        return ()
    try:
        curve = tuple(float(d) for d in text.split(","))
    except ValueError:
        curve = ()
    per_gap, per_level = curve_sizes()
    if len(curve) not in (per_gap, per_level) or not all(0.0 <= d <= 1.0 for d in curve):
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.bridge_curve must be {per_gap} "
                         f"(per gap length) or {per_level} (per gap length and jitter level) "
                         f"comma-separated factors in 0..1 (got {text!r})")
    return curve
