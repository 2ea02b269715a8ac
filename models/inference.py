"""Run a trained cleaning model with onnxruntime: batch cleaning of whole takes.

A model is a folder holding ``gap.onnx`` and ``noise.onnx`` (plus its model card). The ONNX metadata
says which input layout the gap stage wants; :func:`gap_inputs` builds it from the raw stream, and
the same functions feed the streaming cleaner, so batch and live output agree.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from mocapfilter.models.windows import (
    BRIDGE_BINS,
    GAP_LOOKAHEAD,
    LATENCY,
    PAPER_OFFSETS,
    bounded_row,
    bridge_gaps,
    masked_offsets,
    masked_windows,
    noise_windows,
    paper_gap_inputs,
    reach,
)

MODELS_DIR = Path(__file__).resolve().parent / "trained"
DEFAULT_MODEL = "default"
FLEXION_RANGE = (0.0, 180.0)  # deg: an elbow cannot bend past straight or fold through itself
_BATCH = 16384  # rows per onnxruntime call: amortises the call, stays in cache (measured best)
_LIVE_ROWS = 64  # up to this many rows go to the single-threaded session
_PAPER_OFFSETS = tuple(int(o) for o in PAPER_OFFSETS)
# Above this many rows, windows for every frame (sliding views) and then a selection beat the
# per-row gathers (measured: 2x at 2,048 rows of a 2,100-frame history, equal at 256).
_CHUNK_FRAMES = 4096  # batch cleaning computes the gap stage this many frames at a time
_ROWS_VIA_ALL = 512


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
    """One ONNX network with two sessions: 2 threads for batches, 1 for the live path's few rows
    (a second thread halves batch time but adds wake-up cost to a single row)."""

    batch: ort.InferenceSession
    live: ort.InferenceSession

    @classmethod
    def load(cls, path: Path) -> Stage:
        return cls(_session(path, threads=2), _session(path, threads=1))

    def run(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if len(x) <= _LIVE_ROWS:
            return self.live.run(None, {"x": x})[0]
        return np.concatenate([self.batch.run(None, {"x": x[s:s + _BATCH]})[0]
                               for s in range(0, len(x), _BATCH)])


def _session(path: Path, threads: int) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # no busy-wait
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


@dataclass
class CleaningModel:
    """The two ONNX stages of one model and the layout their inputs take."""

    name: str
    kind: str  # "paper" (interpolated strided windows, one elbow per row) or "masked"
    past: int  # masked: frames of history in a gap window
    gap: Stage
    noise: Stage
    folder: Path
    bridge: int = 0  # > 0: a missing sample whose gap ends within this many frames is output on
    # a straight line to the gap's end (windows.bridge_gaps), whatever the networks say
    curve: tuple[float, ...] = ()  # the bridges' damping per gap-length bin: curves, not lines

    def bridged(self, raw: np.ndarray, cleaned: np.ndarray) -> np.ndarray:
        """``cleaned`` (every frame of ``raw``) with the bridged gaps drawn in (windows.bridge_gaps)."""
        if not self.bridge:
            return cleaned
        return bridge_gaps(raw, cleaned, FLEXION_RANGE, self.bridge, self.curve)

    def gap_inputs(self, raw: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Gap-stage input rows for frames ``rows`` (default: all) of ``raw`` ``(n, 2)``."""
        if rows is not None and len(rows) > _ROWS_VIA_ALL:  # the same values, computed faster
            rows = np.asarray(rows)
            if self.kind == "paper":
                return paper_gap_inputs(raw)[:, rows].reshape(-1, 18)
            return masked_windows(raw, self.past)[rows]
        if self.kind == "paper":
            return paper_gap_inputs(raw, rows).reshape(-1, 18)  # left rows, then right rows
        return masked_windows(raw, self.past, rows=rows)

    @property
    def reach(self) -> int:
        """Frames of history before an output frame that its gap-stage input depends on."""
        return reach(PAPER_OFFSETS if self.kind == "paper" else masked_offsets(self.past))

    def run_gap(self, inputs: np.ndarray) -> np.ndarray:
        """Gap-stage outputs ``(n, 2)`` for the rows of :meth:`gap_inputs`."""
        out = self.gap.run(inputs)
        if self.kind == "paper":
            return out.reshape(2, -1).T
        return out

    def run_noise(self, gap_out: np.ndarray) -> np.ndarray:
        """Cleaned ``(m, 2)`` for windows ``(m, 9, 2)`` of gap outputs, within FLEXION_RANGE."""
        if self.kind == "paper":
            rows = np.concatenate([gap_out[:, :, 0], gap_out[:, :, 1]])  # (2m, 9)
            out = self.noise.run(rows).reshape(2, -1).T
        else:
            out = self.noise.run(gap_out)
        return np.clip(out, *FLEXION_RANGE)

    @functools.cached_property
    def _row_offsets(self) -> tuple[int, ...]:
        return tuple(int(o) for o in masked_offsets(self.past))

    def gap_row(self, left: list[float], right: list[float], v: int) -> tuple[float, float]:
        """The gap stage for the one frame ``v`` of the raw history ``left``, ``right`` (plain
        lists, NaN = missing, the last item is the newest frame): the values of
        ``run_gap(gap_inputs(raw, rows=[v]))`` (the same window, the same single-row session),
        without numpy's per-call overhead on one row. The live path: one call per frame."""
        if self.kind == "paper":
            lv = bounded_row(left, v, _PAPER_OFFSETS)[0]
            rv = bounded_row(right, v, _PAPER_OFFSETS)[0]
            out = self.gap.live.run(None, {"x": np.array((lv + rv, rv + lv))})[0]  # (2, 1)
            return float(out[0, 0]), float(out[1, 0])
        offsets = self._row_offsets
        lv, lm = bounded_row(left, v, offsets)
        rv, rm = bounded_row(right, v, offsets)
        x = np.array((lv, rv, lm, rm)).T.copy()[None]  # (1, past + 1 + lookahead, 4), C order
        out = self.gap.live.run(None, {"x": x})[0]  # (1, 2)
        return float(out[0, 0]), float(out[0, 1])

    def noise_row(self, left: list[float], right: list[float]) -> tuple[float, float]:
        """``run_noise`` for one window: the 9 gap outputs of each elbow as plain lists; the
        cleaned (left, right) within FLEXION_RANGE (clipped as ``np.clip`` does, NaN kept)."""
        if self.kind == "paper":
            out = self.noise.live.run(None, {"x": np.array((left, right))})[0]  # (2, 1)
            a, b = float(out[0, 0]), float(out[1, 0])
        else:
            out = self.noise.live.run(None, {"x": np.array((left, right)).T.copy()[None]})[0]
            a, b = float(out[0, 0]), float(out[0, 1])
        lo, hi = FLEXION_RANGE
        return (lo if a < lo else hi if a > hi else a), (lo if b < lo else hi if b > hi else b)

    def gap_outputs(self, raw: np.ndarray) -> np.ndarray:
        """Gap-stage outputs ``(n, 2)`` of every frame of ``raw``, a chunk of frames at a time.

        A frame's input depends only on the frames from ``reach`` before it to GAP_LOOKAHEAD after
        it, so each chunk is computed from its own slice of ``raw`` with that much margin: the same
        values as all at once (tested), with windows that stay in the cache instead of a 300-MB
        array for a 200,000-frame take.
        """
        n = len(raw)
        if n <= _CHUNK_FRAMES:
            return self.run_gap(self.gap_inputs(raw))
        back, ahead = self.reach, GAP_LOOKAHEAD
        parts = []
        for a in range(0, n, _CHUNK_FRAMES):
            b = min(a + _CHUNK_FRAMES, n)
            lo, hi = max(0, a - back), min(n, b + ahead)
            g = self.run_gap(self.gap_inputs(raw[lo:hi]))
            parts.append(g[a - lo:b - lo])
        return np.concatenate(parts)

    def clean(self, raw: np.ndarray) -> np.ndarray:
        """Cleaned ``(n, 2)`` elbows for a whole take ``(n, 2)`` of raw angles (NaN = missing)."""
        raw = np.asarray(raw, dtype=np.float64).reshape(-1, 2)
        if len(raw) == 0:
            return np.zeros((0, 2))
        return self.bridged(raw, self.run_noise(noise_windows(self.gap_outputs(raw))))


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
    meta = gap.live.get_modelmeta().custom_metadata_map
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
    if not 0 <= bridge <= LATENCY:
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.bridge {bridge} is outside 0..{LATENCY}"
                         " (the cleaner's latency)")
    return CleaningModel(meta.get("mocapfilter.name", folder.name), kind, past, gap,
                         Stage.load(folder / "noise.onnx"), folder, bridge, _curve(folder, meta))


def _curve(folder: Path, meta: dict[str, str]) -> tuple[float, ...]:
    """The bridges' damping factors from the ONNX metadata (none: straight bridges)."""
    text = meta.get("mocapfilter.bridge_curve", "")
    if not text:
        return ()
    try:
        curve = tuple(float(d) for d in text.split(","))
    except ValueError:
        curve = ()
    if len(curve) != len(BRIDGE_BINS) + 1 or not all(0.0 <= d <= 1.0 for d in curve):
        raise ModelError(f"{folder / 'gap.onnx'}: mocapfilter.bridge_curve must be "
                         f"{len(BRIDGE_BINS) + 1} comma-separated factors in 0..1 (got {text!r})")
    return curve
