"""Batch cleaning of recorded files: angle-stream CSV, AMC (+ASF) and BVH, written back in kind.

The output has the input's own frames: the same rows, frame numbers and times, at the source rate.
The model is the whole-take offline model unless the caller names another (CLEAN_MODEL; ``clean
--live``: the daemon's live model, through the streaming cleaner: what it publishes, within
KERNEL_TOLERANCE where the daemon's blocks are of other sizes).
The models run at 30 fps, so a stream at ``fps`` is cleaned as ``k = round(fps / 30)``
interleaved phases (120 fps: frames 0, 4, 8, ..., then 1, 5, 9, ...), each a stream of about
30 fps: a phase at exactly 30 fps is cleaned as it is (a 30-fps file: the daemon's values); a
phase at any other rate goes to the 30-fps grid (skeleton.resample), is cleaned there, and
only the correction (cleaned - raw on the grid) is read back at its frames and added to their
values. So every frame is cleaned by a network that saw it, nothing is held at the end, and an
input the model leaves alone comes out exactly as it went in. bench/native_rates.py measures this
against reading back the 30-fps curve (before) and adding the 30-fps correction alone (k = 1),
which keeps a clean take closer but leaves jitter between the grid frames (on real takes with
jitter added it is worse than not cleaning). The phases' cleaned values can disagree by more than
a clean take's own detail; an arm they would leave rougher than it came in takes the 30-fps
correction alone where that is smoother.

Values outside skeleton.angles.PLAUSIBLE_RANGE are rejected (missing samples, counted). A value
the cleaner filled in where the input had none is marked as filled, and so is a seen sample the
model replaced as an outlier (the offline model's outliers, the live model's rejected spikes:
counted as replaced); where the model returns NaN (nothing can be estimated) the output stays
missing (CSV) or keeps the file's value (AMC, BVH).
AMC and BVH copies differ from the input only in the text of the elbow values
(skeleton.textedit): every other byte is as it was read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.models.inference import CleaningModel
from mocapfilter.models.offline import OfflineModel
from mocapfilter.models.streaming import StreamingCleaner
from mocapfilter.skeleton.angles import SIDES, drop_implausible
from mocapfilter.skeleton.anglestream import AngleStream, write_angle_csv
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import PIPELINE_FPS, at_positions, resample
from mocapfilter.skeleton.sources import Arms, detect_kind, find_asf, native_stream

# The model `mocapfilter clean` runs unless --model or --live names another: the whole-take
# offline model (models/offline.py; a recorded take has its future, so gaps are filled from both
# ends; docs/offline_model.md measures it against the live model). Change it here, and nowhere else.
CLEAN_MODEL = "offline"
Model = CleaningModel | OfflineModel  # a live model (streamed) or the whole-take one
_BLOCK = 4096  # frames per streaming-cleaner block: the gap stage's windows stay in the cache
OUTPUT_SUFFIXES = {"angles": (".csv", ".txt"), "kinect": (".csv", ".txt"), "amc": (".amc",),
                   "bvh": (".bvh",)}


@dataclass
class CleanReport:
    """What one ``clean`` did, per arm: samples rejected as implausible, missing in the input
    (rejected ones included), filled by the cleaner, still missing in the output, and seen
    samples the cleaner replaced as outliers."""

    source: Path
    output: Path
    model: str
    cleaned: AngleStream  # the output values at the source's frames (NaN: none)
    rejected: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    filled: dict[str, int] = field(default_factory=dict)
    still_missing: dict[str, int] = field(default_factory=dict)
    replaced: dict[str, int] = field(default_factory=dict)  # seen, replaced as outliers (filled)


def clean30(model: Model, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cleaned ``(n, 2)`` for a 30-fps ``(n, 2)`` stream (NaN = missing), and ``(n, 2)`` bool: the
    seen samples the model replaced as outliers.

    A live model (CleaningModel) runs as the streaming cleaner, a block of frames at a time: the
    values the daemon publishes, and ``model.clean``'s within KERNEL_TOLERANCE (one float32
    kernel, rows summed in another order), in memory that does not grow with the take; it
    replaces the seen samples its despiking rejects (the daemon marks them filled too:
    StreamingCleaner.stage_missing). Any other model is called on the whole take, as
    ``model.clean_marked(raw)`` where it has that (the offline model, which works through it in
    chunks: beside ``raw`` and the output it holds 2 bytes per frame), else ``model.clean(raw)``.
    """
    raw = np.asarray(raw, dtype=np.float64).reshape(-1, 2)
    none = np.zeros(raw.shape, dtype=bool)
    if not isinstance(model, CleaningModel):
        if hasattr(model, "clean_marked"):
            out, replaced = model.clean_marked(raw)
            return np.asarray(out, dtype=np.float64).reshape(-1, 2), replaced
        return np.asarray(model.clean(raw), dtype=np.float64).reshape(-1, 2), none
    cleaner = StreamingCleaner(model)
    out = np.empty_like(raw)
    made_up = np.zeros(raw.shape, dtype=bool)

    def take(first: int, block: np.ndarray) -> None:
        out[first:first + len(block)] = block
        made_up[first:first + len(block)] = cleaner.stage_missing(first, len(block))

    for a in range(0, len(raw), _BLOCK):
        take(*cleaner.push_block(raw[a:a + _BLOCK]))
    take(*cleaner.flush_block())
    return out, made_up & np.isfinite(raw)


def phases(fps: float) -> int:
    """How many interleaved phases of about 30 fps a stream at ``fps`` is cleaned as (1 below 45)."""
    return max(1, int(fps / PIPELINE_FPS + 0.5))


def clean_phases(model: Model, values: np.ndarray, fps: float, k: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cleaned ``(n, 2)`` for ``(n, 2)`` values on a uniform grid at ``fps``, as ``k`` interleaved
    phases (frames p, p + k, ...) each cleaned at 30 fps, or through the 30-fps grid with only the
    correction read back where a phase is at another rate (see the module docstring); and the
    samples replaced as outliers (through the grid: where the grid frame nearest was)."""
    values = np.asarray(values, dtype=np.float64).reshape(-1, 2)
    rate = fps / k
    if k == 1 and rate == PIPELINE_FPS:
        return clean30(model, values)
    out = np.empty_like(values)
    replaced = np.zeros(values.shape, dtype=bool)
    for p in range(k):
        phase = values[p::k]
        if rate == PIPELINE_FPS:
            out[p::k], replaced[p::k] = clean30(model, phase)
            continue
        grid = resample(phase, rate, PIPELINE_FPS)
        cleaned, marks = clean30(model, grid)
        out[p::k] = correction_back(phase, rate, grid, cleaned)
        if len(marks):
            nearest = np.minimum(np.rint(np.arange(len(phase)) * (PIPELINE_FPS / rate)).astype(int),
                                 len(marks) - 1)
            replaced[p::k] = marks[nearest]
    return out, replaced


def correction_back(values: np.ndarray, fps: float, grid: np.ndarray, cleaned: np.ndarray
                    ) -> np.ndarray:
    """``(n, 2)`` values at ``fps`` with the correction a 30-fps cleaning made (``cleaned - grid``,
    both ``(m, 2)`` on the 30-fps grid of ``values``) read at their own frames and added; a missing
    value takes the cleaned curve there. Past the last grid frame the correction is held, never a
    value; NaN where ``cleaned`` has nothing (the caller keeps its own value there)."""
    where = np.arange(len(values)) * (PIPELINE_FPS / fps)
    residual = values - at_positions(grid, where)  # 0 on a grid frame; NaN: nothing to add
    base = at_positions(cleaned, where)
    return np.where(np.isfinite(residual), base + residual, base)


def roughness(x: np.ndarray) -> float:
    """Second-difference RMS of a curve (NaN-aware), the measure of jitter the guard keeps."""
    d2 = np.diff(np.asarray(x, dtype=np.float64), 2)
    d2 = d2[np.isfinite(d2)]
    return float(np.sqrt(np.mean(d2 ** 2))) if d2.size else np.nan


def clean_native(model: Model, values: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Cleaned ``(n, 2)`` for ``(n, 2)`` values on a uniform grid at ``fps``, and the samples
    replaced as outliers: :func:`phases` phases; an arm the phases would leave rougher than it
    came in, where the 30-fps correction alone would not, takes that instead (with the live model
    on the 114 CMU takes: one arm of one take, 09_06)."""
    k = phases(fps)
    out, replaced = clean_phases(model, values, fps, k)
    if k == 1:
        return out, replaced
    single, single_replaced = clean_phases(model, values, fps, 1)
    for arm in range(2):
        if roughness(out[:, arm]) > max(roughness(values[:, arm]), roughness(single[:, arm])):
            out[:, arm], replaced[:, arm] = single[:, arm], single_replaced[:, arm]
    return out, replaced


def clean_stream(model: Model, stream: AngleStream) -> tuple[AngleStream, dict[str, int]]:
    """The cleaned stream at ``stream``'s own rows, with filled flags (missing samples given a
    value, seen ones replaced as outliers); and the implausible samples rejected per arm. Dropped
    frames (frame-number jumps) are missing samples to the cleaner; where the model returns NaN
    (nothing can be estimated) the input's value stays, or none."""
    n = len(stream)
    values = np.empty((n, 2))
    rejected = {}
    for k, side in enumerate(SIDES):
        values[:, k], rejected[side] = drop_implausible(getattr(stream, side))
    index = stream.frame - stream.frame[0] if n else stream.frame
    if n == 0:
        cleaned, replaced = values.copy(), np.zeros(values.shape, dtype=bool)
    elif index[-1] == n - 1:  # no dropped frames: the rows are the grid
        cleaned, replaced = clean_native(model, values, stream.fps)
    else:
        grid = np.full((int(index[-1]) + 1, 2), np.nan)
        grid[index] = values
        cleaned, replaced = (a[index] for a in clean_native(model, grid, stream.fps))
    np.copyto(cleaned, values, where=np.isnan(cleaned))  # nothing estimated: the input stays
    filled = (np.isnan(values) | replaced) & np.isfinite(cleaned)
    out = AngleStream(stream.frame, stream.time, cleaned[:, 0], cleaned[:, 1], stream.fps,
                      left_filled=filled[:, 0], right_filled=filled[:, 1])
    return out, rejected


def check_output(source: Path, output: Path, kind: str) -> None:
    """The output must be of the input's format: ``clean x.csv -o y.bvh`` is an error."""
    if output.suffix.lower() not in OUTPUT_SUFFIXES[kind]:
        raise MocapFormatError(output, None, f"the output of {source.name} ({kind}) must end in "
                               f"{' or '.join(OUTPUT_SUFFIXES[kind])}: clean writes the input's "
                               "format")


def clean_file(model: Model, source: str | Path, output: str | Path,
               asf: str | Path | None = None, fps: float | None = None,
               kind: str | None = None, arms: Arms | None = None) -> CleanReport:
    """Clean ``source`` into ``output`` (same format); returns what was done."""
    source, output = Path(source), Path(output)
    kind = kind or detect_kind(source)
    check_output(source, output, kind)
    stream = native_stream(source, asf=asf, fps=fps, kind=kind, arms=arms)
    cleaned, rejected = clean_stream(model, stream)
    report = CleanReport(source, output, model.name, cleaned, rejected)
    if kind in ("angles", "kinect"):
        write_angle_csv(cleaned, output)
        written = (cleaned.left, cleaned.right)
    elif kind == "amc":
        written = write_amc_elbows(source, output, asf, stream.fps, cleaned)
    else:
        written = write_bvh_elbows(source, output, cleaned, arms)
    for k, side in enumerate(SIDES):
        missing = np.isnan(drop_implausible(getattr(stream, side))[0])
        given = np.isfinite(written[k])
        report.missing[side] = int(missing.sum())
        report.filled[side] = int((missing & given).sum())
        report.still_missing[side] = report.missing[side] - report.filled[side]
        report.replaced[side] = int((getattr(cleaned, f"{side}_filled") & ~missing & given).sum())
    return report


def _text(path: Path) -> str:
    """A file's text exactly as stored (the readers accepted it, so it is UTF-8)."""
    return path.read_bytes().decode("utf-8")


def _write_text(path: Path, text: str) -> None:
    path.write_bytes(text.encode("utf-8"))


def write_amc_elbows(source: Path, output: Path, asf: str | Path | None, fps: float,
               cleaned: AngleStream) -> tuple[np.ndarray, np.ndarray]:
    """The AMC with only the elbows' ``rx`` text changed to ``cleaned`` (NaN: the file's value
    stays); returns the values the copy took per arm (deg; NaN where the frame lists no such
    bone, or ``cleaned`` has none). Used by ``clean`` and the ``amc`` plugin."""
    from mocapfilter.skeleton.amc import read_amc
    from mocapfilter.skeleton.angles import ELBOW_BONE
    from mocapfilter.skeleton.asf import read_asf
    from mocapfilter.skeleton.textedit import named_line_token_spans, replace_spans

    skeleton = read_asf(asf or find_asf(source))
    motion = read_amc(source, skeleton, fps)
    text = _text(source)
    spans, tokens = [], []
    written = np.full((len(motion), 2), np.nan)
    for k, side in enumerate(SIDES):
        bone = ELBOW_BONE[side]
        if bone not in motion.channels:
            continue
        dof = skeleton.bones[bone].dof
        index = dof.index("rx") if "rx" in dof else 0
        present = np.flatnonzero(~np.isnan(motion.channels[bone]).all(axis=1))
        a, b = named_line_token_spans(text, bone, index + 1)
        if len(a) != len(present):
            raise MocapFormatError(source, None, f"found {len(a)} {bone} lines for {len(present)} "
                                   "frames that list it (a layout this writer does not know)")
        new = np.asarray(getattr(cleaned, side), dtype=float)[present]
        written[present, k] = new
        new = np.radians(new) if motion.angle_unit == "rad" else new
        change = np.isfinite(new) & (new != motion.channels[bone][present, index])
        spans.append(np.column_stack([a[change], b[change]]))
        tokens += [repr(v) for v in new[change].tolist()]
    spans_all = np.concatenate(spans)  # a motion with no elbow bone was refused when read
    order = np.argsort(spans_all[:, 0], kind="stable")
    _write_text(output, replace_spans(text, spans_all[order, 0], spans_all[order, 1],
                                      [tokens[i] for i in order.tolist()]))
    return written[:, 0], written[:, 1]


def write_bvh_elbows(source: Path, output: Path, cleaned: AngleStream, arms: Arms | None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The BVH with only the elbow joints' rotation values changed (their text, where a value
    changed) to the flexion ``cleaned`` (NaN: the file's value stays); returns the flexion the
    copy took per arm (deg; NaN where it took none). Used by ``clean`` and the ``bvh`` plugin."""
    from mocapfilter.skeleton.bvh import read_bvh, resolve_arms
    from mocapfilter.skeleton.elbow_edit import set_elbow
    from mocapfilter.skeleton.textedit import line_starts, line_token_spans, replace_spans

    bvh = read_bvh(source)
    found = resolve_arms(bvh, arms, source)
    before = bvh.motion.copy()
    for side in SIDES:
        arm = found[side]
        if arm is None:
            continue
        curve = np.asarray(getattr(cleaned, side), dtype=float)
        unknown = ~np.isfinite(curve)
        cols = bvh.channel_index(arm[1])
        try:
            set_elbow(bvh, side, np.where(unknown, 0.0, curve), arm)
        except ValueError as exc:
            raise MocapFormatError(source, None, str(exc)) from None
        bvh.motion[unknown, cols] = before[unknown, cols]
    differs = bvh.motion != before
    columns = np.flatnonzero(differs.any(axis=0))  # the elbow joints' rotation channels
    rows = np.flatnonzero(differs.any(axis=1))
    text = _text(source)
    assert bvh.frame_lines is not None  # a BVH with arms has channels
    a, b = line_token_spans(text, line_starts(text)[bvh.frame_lines[rows]], columns.tolist())
    differs = differs[np.ix_(rows, columns)]
    tokens = [repr(v) for v in bvh.motion[np.ix_(rows, columns)][differs].tolist()]
    _write_text(output, replace_spans(text, a[differs], b[differs], tokens))
    left, right = (np.asarray(getattr(cleaned, side)) if found[side] else np.full(len(bvh), np.nan)
                   for side in SIDES)
    return left, right
