"""The benchmark's real recordings, which have no ground truth: Kinect v2 gestures (labanotation),
Kinect v1 strikes (PRECOG) and an RGB-D excerpt (colour + depth PNGs, the TUM / Bonn layout) whose
elbows come from the product's own pose + depth path (BlazePose on the colour image, lifted with
the registered depth: ``skeleton.pose.PoseTracker`` and ``skeleton.lift.arm_angles``, the per-frame
step of ``replay.graph.angles_from_pair``). Every method cleans them; the report says how much
each smooths (jerk: mean |third difference|) and how much motion it keeps (the 5-95 % range of
motion), against the classic first step, linear fill + a 9-tap quadratic Savitzky-Golay (SG9).

The tuned baselines cannot be tuned on data without ground truth, so for each set they are tuned on
CMU takes corrupted like it: the heavy-tailed recipe of the benchmark (evaluate.HEAVY) at the set's
own measured jitter level (the robust SD of the residual around SG9, as bench/measure_kinect_jitter.py
measures it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from mocapfilter.models.corruption import protocol_jitter
from mocapfilter.models.inference import CleaningModel
from mocapfilter.models.training import baselines
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.evaluate import HEAVY, TUNE_FRAMES, TUNED, run_method
from mocapfilter.models.training.metrics import range_of_motion

ROM_GOAL = 0.03  # the range of motion kept within 3 % of SG9's
JERK_GOAL = 1.5  # ... with a jerk at least 1.5x lower than SG9's
BASELINE_ORDER = ("linear", "sg9", *TUNED)
PLOTTED = {"Seq1_1", "Seq4_5", "Seq6_9"}  # PRECOG takes drawn (every labanotation take is)


@dataclass
class Recording:
    """One real take: both elbows ``(n, 2)`` at 30 fps, NaN = missing."""

    name: str
    sensor: str  # "Kinect v2", "Kinect v1" or RGBD_SENSOR
    raw: np.ndarray


def read_recordings(folder: str | Path) -> list[Recording]:
    """Every Kinect v2 skeleton CSV and PRECOG (Kinect v1) CSV in ``folder`` or its subfolders
    (the format from the first line: PRECOG's names the joints)."""
    from mocapfilter.skeleton.precog import JOINTS, precog_elbows, read_precog_csv
    from mocapfilter.skeleton.sources import native_stream, to_rate

    out = []
    for path in sorted(Path(folder).rglob("*.csv")):
        with open(path, encoding="utf-8", errors="replace") as handle:
            first = handle.readline()
        if first.startswith(JOINTS[0]):
            elbows = precog_elbows(read_precog_csv(path))
            out.append(Recording(path.stem, "Kinect v1", np.stack([elbows["left"],
                                                                   elbows["right"]], 1)))
        else:
            stream = to_rate(native_stream(path, kind="kinect"), 30.0)
            out.append(Recording(path.stem, "Kinect v2", np.stack([stream.left, stream.right], 1)))
    return out


RGBD_SENSOR = "RGB-D, pose + depth"
RGBD_DEPTH_SCALE_M = 1 / 5000  # TUM RGB-D and Bonn depth PNGs: value / 5000 = metres
MIN_CONFIDENCE = 0.5  # per-arm confidence below which the raw angle is missing (config.toml's
# [filter] min_confidence default, as the daemon runs it)


def read_rgbd(folder: str | Path, intrinsics: tuple[float, float, float, float]) -> Recording:
    """Both elbows of the person the pose tracker follows through an RGB-D folder (``rgb/``,
    ``depth/`` and ``associations.txt``: ``rgb_time rgb_file depth_time depth_file`` per line),
    one sample per colour/depth pair in the listed order, as the daemon takes one per camera
    frame. (models/ cannot import replay.rgbd_import, which reads the same list for sessions.)"""
    import cv2

    from mocapfilter.skeleton.lift import ArmLifter, Intrinsics, arm_angles
    from mocapfilter.skeleton.pose import PoseTracker

    folder = Path(folder)
    listing = folder / "associations.txt"
    pairs = [line.split() for line in listing.read_text(encoding="utf-8").splitlines()
             if line.strip() and not line.startswith("#")]
    if not pairs or any(len(p) < 4 for p in pairs):
        raise ValueError(f"{listing}: expected lines of 'rgb_time rgb_file depth_time depth_file'")
    k = Intrinsics(*intrinsics)
    tracker, lifter = PoseTracker(), ArmLifter(k)
    raw = np.full((len(pairs), 2), np.nan)
    for i, (_, rgb, _, depth) in enumerate(p[:4] for p in pairs):
        bgr = cv2.imread(str(folder / rgb), cv2.IMREAD_COLOR)
        dep = cv2.imread(str(folder / depth), cv2.IMREAD_UNCHANGED)
        if bgr is None or dep is None:
            raise ValueError(f"{listing}: cannot read {rgb if bgr is None else depth}")
        arms = arm_angles(tracker.track(bgr), dep, k, MIN_CONFIDENCE, lifter, RGBD_DEPTH_SCALE_M)
        raw[i] = arms["left"][0], arms["right"][0]
    return Recording(folder.name, RGBD_SENSOR, raw)


def _sg9_kernel() -> np.ndarray:
    pos = np.arange(-4, 5) / 4.0
    vander = np.vander(pos, 3, increasing=True)
    return (vander @ np.linalg.pinv(vander))[4]


def residual_sigma(x: np.ndarray) -> float:
    """The white-noise level of one curve: 1.4826 x MAD of its residual around SG9 (windows of 9
    valid samples), over sqrt(1 - h0) for the part of the noise the smooth absorbs; NaN with
    no such window."""
    if len(x) < 9:
        return float("nan")
    kernel = _sg9_kernel()
    win = sliding_window_view(np.asarray(x, dtype=float), 9)
    win = win[np.isfinite(win).all(axis=1)]
    if not len(win):
        return float("nan")
    res = win[:, 4] - win @ kernel
    return float(1.4826 * np.median(np.abs(res - np.median(res))) / np.sqrt(1.0 - kernel[4]))


def jerk_sums(x: np.ndarray) -> tuple[float, int]:
    """Sum and count of |third difference| over the finite ones (to pool curves)."""
    d = np.abs(np.diff(np.asarray(x, dtype=float), n=3))
    d = d[np.isfinite(d)]
    return float(d.sum()), int(d.size)


def tuned_for(level: float, takes: list[Take]) -> dict[str, dict]:
    """The tuned baselines' parameters on ``takes`` under the heavy-tailed recipe at ``level``."""
    rng = np.random.default_rng(0)
    noise = replace(HEAVY, jitter_sigma=level)
    data = [(c.raw, c.clean) for c in (protocol_jitter(t.elbows[:TUNE_FRAMES], t.fps, rng,
                                                       noise=noise) for t in takes)]
    return {m: baselines.tune(name, data) for m, name in TUNED.items()}


@dataclass
class SetScores:
    """One sensor's recordings under every method: pooled jerk and per-curve ranges of motion."""

    level: float  # median residual_sigma over the curves (deg)
    params: dict[str, dict]
    jerk: dict[str, float]  # pooled mean |third difference| (deg/frame^3)
    rom: dict[str, list[float]]  # per curve (take, arm): range of motion (deg)
    curves: list[str]
    coverage: dict[str, float]  # share of the curves' samples the method gave a value


def score_set(recordings: list[Recording], models: dict[str, CleaningModel], takes: list[Take],
              on_output=None) -> SetScores:
    """Every method on one sensor's recordings (curves with no valid sample are left out)."""
    levels = [residual_sigma(r.raw[:, k]) for r in recordings for k in (0, 1)]
    level = float(np.nanmedian(levels))
    params = tuned_for(level, takes)
    methods = [*BASELINE_ORDER, *models]
    sums = {m: [0.0, 0] for m in methods}
    valued = {m: 0 for m in methods}
    samples = 0
    rom: dict[str, list[float]] = {m: [] for m in methods}
    curves = []
    for rec in recordings:
        outputs = {m: run_method(m, rec.raw, params, models) for m in methods}
        if on_output is not None:
            on_output(rec, outputs)
        for k, side in enumerate(("left", "right")):
            if not np.isfinite(rec.raw[:, k]).any():
                continue
            curves.append(f"{rec.name} {side}")
            samples += len(rec.raw)
            for m, out in outputs.items():
                s, n = jerk_sums(out[:, k])
                sums[m][0] += s
                sums[m][1] += n
                rom[m].append(float(range_of_motion(out[:, k])))
                valued[m] += int(np.isfinite(out[:, k]).sum())
    jerk = {m: s / max(n, 1) for m, (s, n) in sums.items()}
    return SetScores(level, params, jerk, rom, curves, {m: v / max(samples, 1) for m, v in valued.items()})


def rom_ratio(s: SetScores, method: str) -> float:
    """The median over the curves of ``method``'s range of motion over SG9's."""
    return float(np.median(np.array(s.rom[method]) / np.array(s.rom["sg9"])))


def goal_met(s: SetScores, method: str) -> bool:
    """Issue 11's real-data goal: jerk at least JERK_GOAL x lower than SG9's, the range of
    motion within ROM_GOAL of SG9's (median over the curves)."""
    return s.jerk[method] / s.jerk["sg9"] <= 1.0 / JERK_GOAL and abs(rom_ratio(s, method) - 1.0) <= ROM_GOAL


def format_sets(sets: dict[str, SetScores], count: dict[str, int]) -> str:
    """Markdown: per sensor and method, jerk against the raw input and SG9, range of motion
    against SG9 (median and range over the curves, and the share within ROM_GOAL), and whether
    the goal (jerk JERK_GOAL x lower than SG9's, range of motion within ROM_GOAL) is met; and the
    share of samples the method gave a value (jerk and range of motion are over those)."""
    lines = ["| recordings | method | jerk / raw | jerk / SG9 | range of motion / SG9: median "
             "(min-max) | curves within 3 % | goal met | coverage |",
             "|---|---|---:|---:|---|---:|---|---:|"]
    for sensor, s in sets.items():
        takes = f"{count[sensor]} take{'s' if count[sensor] != 1 else ''}"
        label = f"{sensor} ({takes}, {len(s.curves)} curves, jitter {s.level:.2f} deg)"
        sg9_rom = np.array(s.rom["sg9"])
        for m in s.jerk:
            ratio = np.array(s.rom[m]) / sg9_rom
            within = float(np.mean(np.abs(ratio - 1.0) <= ROM_GOAL))
            jerk_sg9, met = s.jerk[m] / s.jerk["sg9"], goal_met(s, m)
            lines.append(f"| {label} | {m} | {s.jerk[m] / s.jerk['linear']:.2f} | {jerk_sg9:.2f} | "
                         f"{np.median(ratio):.3f} ({ratio.min():.2f}-{ratio.max():.2f}) | "
                         f"{within:.2f} | {'yes' if met else 'no'} | {s.coverage[m]:.3f} |")
    return "\n".join(lines)


def real_report(folder: str | Path | None, models: dict[str, CleaningModel], takes: list[Take],
                plot_dir: Path | None = None, rgbd: str | Path | None = None,
                intrinsics: tuple[float, float, float, float] | None = None) -> tuple[str, dict]:
    """Clean every real recording under ``folder`` (Kinect CSVs) and, with ``rgbd``, the elbows
    of that RGB-D folder (colour camera ``intrinsics``: fx, fy, cx, cy in pixels); the markdown
    summary and the JSON record."""
    from mocapfilter.models.plot import Curve, plot_panels

    recordings = read_recordings(folder) if folder else []
    if rgbd:
        if intrinsics is None:
            raise ValueError(f"{rgbd}: an RGB-D folder needs the colour camera's intrinsics")
        recordings.append(read_rgbd(rgbd, intrinsics))

    def plot(rec: Recording, outputs: dict[str, np.ndarray]) -> None:
        if plot_dir is None or (rec.sensor == "Kinect v1" and rec.name not in PLOTTED):
            return
        shown = [m for m in ("default", "offline", "sg9", "sg_tuned") if m in outputs]
        panels = [(f"{rec.name}: {side} elbow (real {rec.sensor}, no ground truth)",
                   [Curve("raw", rec.raw[:, k], dotted=True)]
                   + [Curve(m, outputs[m][:, k]) for m in shown])
                  for k, side in enumerate(("left", "right"))]
        prefix = {"Kinect v2": "kinect", "Kinect v1": "precog"}.get(rec.sensor, "rgbd")
        plot_panels(plot_dir / f"{prefix}_{rec.name}.png", np.arange(len(rec.raw)) / 30.0, panels)

    sets, count = {}, {}
    for sensor in dict.fromkeys(r.sensor for r in recordings):  # as read: v2, v1, RGB-D
        chosen = [r for r in recordings if r.sensor == sensor]
        count[sensor] = len(chosen)
        sets[sensor] = score_set(chosen, models, takes, plot)
    record = {sensor: {"level": s.level, "tuned": s.params, "jerk": s.jerk,
                       "range_of_motion": s.rom, "curves": s.curves, "coverage": s.coverage,
                       "jerk_over_sg9": {m: s.jerk[m] / s.jerk["sg9"] for m in s.jerk},
                       "rom_over_sg9": {m: rom_ratio(s, m) for m in s.jerk},
                       "goal_met": {m: goal_met(s, m) for m in s.jerk}}
              for sensor, s in sets.items()}
    return format_sets(sets, count), record
