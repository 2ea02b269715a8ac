"""A parametric walk: the project's own sample motion, so a fresh clone needs no motion capture data.

Every rotation channel is a mean plus three Fourier harmonics of the gait phase; the few numbers
(and the skeleton's offsets) were fitted to the CMU walks of subjects 07 and 35 by
``bench/fit_gait.py``, which reads the data and prints the literals below. Only the numbers are in
the repository, not the data files.

The cycle starts (phase 0) at the left thigh's most forward swing. :func:`walk_bvh` adds a small
seeded cycle-to-cycle variation of period and amplitude, so the sample is not a perfect loop (a
filter tested on it must not be able to lock onto an exact repetition).

    python -m skeleton.gait --write skeleton/data/sample_walk.bvh
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.bvh import Bvh, BvhJoint, write_bvh

HARMONICS = 3
ROTATIONS = ("Zrotation", "Xrotation", "Yrotation")  # as skeleton.convert.amc_to_bvh writes them
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", *ROTATIONS)
DECIMALS = 4  # channel values are rounded so the bundled file stays small (~130 kB)


@dataclass(frozen=True)
class GaitModel:
    """Fitted walk: ``channels[joint][k]`` is ``(mean, cos1, sin1, cos2, sin2, cos3, sin3)`` of the
    joint's k-th channel (root: ROOT_CHANNELS, others: ROTATIONS) over the phase in cycles.

    Root Xposition is lateral sway and Zposition the forward residual: the walker progresses by
    ``period * speed`` per cycle along +Z (a cycle is two steps), on top of that residual."""

    period: float  # s per gait cycle
    speed: float  # cm/s, forward
    channels: dict[str, tuple[tuple[float, ...], ...]]


# (name, parent, OFFSET, End Site or None), centimetres, parents first in BVH file order. CMU bone
# names; a joint sits where its bone starts, as in skeleton.convert. Averaged over 07.asf and 35.asf
# (ASF length / 0.45 inch, * 2.54), left/right mirrored to one figure; merged bones: lowerback +
# upperback, lowerneck + upperneck ("neck"), hipjoint into the femur's offset, wrist + hand, foot +
# toes. Printed by bench/fit_gait.py.
Joint = tuple[str, str | None, tuple[float, float, float], tuple[float, float, float] | None]
SKELETON: tuple[Joint, ...] = (
    ("root", None, (0.0, 0.0, 0.0), None),
    ("lowerback", "root", (0.0, 0.0, 0.0), None),
    ("thorax", "lowerback", (0.3, 23.9, -1.2), None),
    ("neck", "thorax", (0.2, 12.0, -0.2), None),
    ("head", "neck", (0.2, 17.8, -0.2), (0.2, 9.2, -0.7)),
    ("lclavicle", "thorax", (0.0, 12.0, -0.2), None),
    ("lhumerus", "lclavicle", (18.9, 5.2, -1.0), None),
    ("lradius", "lhumerus", (29.1, 0.0, 0.0), None),
    ("lwrist", "lradius", (19.6, 0.0, 0.0), (13.4, 0.0, 0.0)),
    ("rclavicle", "thorax", (0.0, 12.0, -0.2), None),
    ("rhumerus", "rclavicle", (-18.9, 5.2, -1.0), None),
    ("rradius", "rhumerus", (-29.1, 0.0, 0.0), None),
    ("rwrist", "rradius", (-19.6, 0.0, 0.0), (-13.4, 0.0, 0.0)),
    ("lfemur", "root", (9.7, -10.2, 3.8), None),
    ("ltibia", "lfemur", (14.0, -38.6, 0.0), None),
    ("lfoot", "ltibia", (14.7, -40.4, 0.0), (1.1, -3.1, 18.0)),
    ("rfemur", "root", (-9.7, -10.2, 3.8), None),
    ("rtibia", "rfemur", (-14.0, -38.6, 0.0), None),
    ("rfoot", "rtibia", (-14.7, -40.4, 0.0), (-1.1, -3.1, 18.0)),
)

# Fitted by bench/fit_gait.py on CMU 07_01..07_12, 35_01, 35_10 (120 fps walks); paste its output.
GAIT_COEFFICIENTS = GaitModel(period=1.155, speed=138.0, channels={
    "root": (
        (0.00, -0.93, 2.29, -0.02, -0.13, -0.14, 0.05),
        (97.19, 0.42, 0.50, -1.56, -0.73, 0.28, 0.09),
        (0.00, 0.46, -0.27, -0.25, 1.68, -0.08, 0.10),
        (-0.38, -4.09, 2.83, -0.01, 0.31, -1.63, 0.51),
        (5.53, 0.80, -0.25, 1.11, -0.14, 0.03, 0.16),
        (-1.96, -5.57, -2.14, 0.02, -0.49, 0.61, 0.45),
    ),
    "lowerback": (
        (0.44, 4.94, -3.11, -0.08, -0.52, 1.99, -1.10),
        (-2.99, 0.40, 0.44, -0.89, -0.45, 0.08, 0.20),
        (-0.79, 8.42, 1.05, -0.11, 0.29, -0.39, 0.18),
    ),
    "thorax": (
        (3.51, -1.50, -0.27, -0.03, 0.15, -0.13, 0.29),
        (1.33, -0.55, 0.00, 0.80, -0.17, 0.12, -0.16),
        (-0.28, 2.39, 0.32, -0.07, 0.08, -0.13, 0.06),
    ),
    "neck": (
        (0.26, 0.62, 0.23, -0.12, 0.16, -0.05, 0.32),
        (-0.33, -1.11, -0.01, -0.46, -0.59, -0.25, -0.07),
        (-4.14, -2.75, 0.22, 0.10, 0.36, -0.05, -0.63),
    ),
    "head": (
        (5.27, 0.33, -0.08, 0.09, 0.08, -0.02, 0.12),
        (10.56, -0.42, 0.28, -0.18, -0.08, -0.09, -0.02),
        (-1.69, -0.79, 0.06, 0.02, 0.11, -0.01, -0.19),
    ),
    "lclavicle": (
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
    ),
    "lhumerus": (
        (-82.33, -15.65, 3.33, 6.30, 0.06, 1.06, 2.38),
        (32.78, -14.29, -6.94, -4.82, -6.30, 0.77, -2.61),
        (1.47, 24.81, -2.03, -3.44, 0.77, -0.51, -1.38),
    ),
    "lradius": (
        (13.03, -4.92, -2.21, 0.46, -1.04, -0.27, -0.61),
        (-3.06, 2.13, 0.87, -0.55, 0.09, 0.19, 0.23),
        (-23.17, 9.10, 4.05, -1.05, 1.79, 0.53, 1.12),
    ),
    "lwrist": (
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (-0.47, 11.69, 5.58, 2.37, 4.81, 0.61, 2.49),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
    ),
    "rclavicle": (
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
    ),
    "rhumerus": (
        (81.09, -11.35, 2.34, -4.75, 0.59, -0.17, 2.06),
        (32.75, 12.33, 4.28, -1.13, -5.56, -0.57, 1.41),
        (-5.38, 17.81, -1.19, 2.33, -0.80, 0.25, -1.48),
    ),
    "rradius": (
        (-16.06, -4.57, -1.39, -0.90, 1.30, -0.01, -0.45),
        (-4.54, -2.67, -0.51, -0.73, 0.63, -0.15, -0.13),
        (28.89, 8.84, 2.50, 1.87, -2.43, 0.10, 0.80),
    ),
    "rwrist": (
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
        (-12.36, -6.85, -3.67, -0.04, 3.61, 0.49, -1.58),
        (0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00),
    ),
    "lfemur": (
        (-21.76, 4.73, -6.30, -1.09, 1.13, 2.53, -0.95),
        (-16.70, -27.80, 1.96, 6.18, 1.71, -1.63, -2.32),
        (-1.53, -11.19, -2.10, 0.19, 3.57, -1.60, -0.62),
    ),
    "ltibia": (
        (-6.03, -1.22, 7.22, 6.60, -1.46, -1.89, -3.45),
        (28.46, 9.00, -13.74, -16.80, 6.43, 4.58, 3.72),
        (14.16, 3.85, -10.48, -11.02, 3.21, 3.30, 4.15),
    ),
    "lfoot": (
        (0.66, 1.08, -0.86, -0.52, -0.58, -0.24, 0.27),
        (-9.91, -2.49, -3.28, 2.40, 8.44, 0.45, -1.44),
        (1.54, 4.68, -5.01, -0.95, 2.33, 2.52, -0.48),
    ),
    "rfemur": (
        (25.58, 2.28, -6.39, 0.66, -1.22, 1.98, -1.17),
        (-14.84, 25.66, -1.27, 5.55, 1.27, 2.29, 2.05),
        (8.92, -12.32, -1.76, 2.52, -2.82, -1.72, 1.19),
    ),
    "rtibia": (
        (6.99, -1.54, 7.46, -6.89, 1.66, -1.54, -3.80),
        (32.30, -9.04, 12.56, -15.25, 5.85, -5.02, -3.10),
        (-16.17, 4.06, -10.39, 10.83, -3.18, 3.19, 4.41),
    ),
    "rfoot": (
        (-0.18, 1.17, -1.37, -0.66, 0.45, -0.25, -0.33),
        (-10.32, 8.55, 2.81, 1.41, 9.73, 0.64, -1.03),
        (0.82, 2.45, -8.13, 0.33, -2.53, 2.49, -0.57),
    ),
})


def harmonics(phase: np.ndarray, amplitude: np.ndarray | float = 1.0) -> np.ndarray:
    """Design matrix ``(n, 1 + 2*HARMONICS)``: 1, then cos/sin of k*2*pi*phase scaled by
    ``amplitude`` (so the variation changes the swing, not the mean posture)."""
    phase = np.asarray(phase, dtype=float)
    scale = np.broadcast_to(np.asarray(amplitude, dtype=float), phase.shape)
    columns = [np.ones_like(phase)]
    for k in range(1, HARMONICS + 1):
        angle = 2.0 * np.pi * k * phase
        columns += [scale * np.cos(angle), scale * np.sin(angle)]
    return np.stack(columns, axis=-1)


def model_bvh(phase: np.ndarray, fps: float, model: GaitModel = GAIT_COEFFICIENTS,
              amplitude: np.ndarray | float = 1.0,
              skeleton: Sequence[Joint] = SKELETON) -> Bvh:
    """The model's pose at each ``phase`` (cycles, increasing), as a BVH at ``fps``."""
    phase = np.asarray(phase, dtype=float)
    basis = harmonics(phase, amplitude)
    joints: dict[str, BvhJoint] = {}
    columns = []
    for name, parent, offset, end in skeleton:
        channels = ROOT_CHANNELS if parent is None else ROTATIONS
        joints[name] = BvhJoint(name, np.array(offset, dtype=float), channels, [],
                                None if end is None else np.array(end, dtype=float), parent)
        if parent is not None:
            joints[parent].children.append(name)
        coefficients = np.asarray(model.channels[name], dtype=float)  # (channels, 7)
        columns.append(basis @ coefficients.T)
    motion = np.concatenate(columns, axis=1)
    motion[:, 2] += model.period * model.speed * phase  # root Zposition: forward progress
    return Bvh(joints, skeleton[0][0], 1.0 / fps, motion, None)


def cycle_phase(n: int, fps: float, period: float, seed: int, variation: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Phase (cycles) and amplitude factor of ``n`` frames: each cycle gets its own period and
    amplitude, ``1 + variation * N(0, 1)`` (clipped to +-3 sigma). Phase is continuous; the
    amplitude is interpolated between cycle centres so no channel jumps at a cycle boundary."""
    rng = np.random.default_rng(seed)
    cycles = int(np.ceil(n / fps / period / (1.0 - 3.0 * variation))) + 2
    jitter = np.clip(rng.standard_normal((2, cycles)), -3.0, 3.0) * variation
    starts = np.concatenate([[0.0], np.cumsum(period * (1.0 + jitter[0]))])
    phase = np.interp(np.arange(n) / fps, starts, np.arange(cycles + 1.0))
    amplitude = np.interp(phase, np.arange(cycles) + 0.5, 1.0 + jitter[1])
    return phase, amplitude


def walk_bvh(seconds: float = 10.0, fps: float = 30.0, seed: int = 0,
             variation: float = 0.05) -> Bvh:
    """``seconds`` of walking along +Z at ``fps`` from the fitted model, with a seeded
    cycle-to-cycle variation (``variation`` = relative s.d. of period and amplitude; 0 = exact
    loop). Values rounded to DECIMALS, so the written file reads back identical."""
    if not fps > 0 or not seconds > 0:
        raise ValueError(f"seconds and fps must be > 0, got {seconds}, {fps}")
    if not 0.0 <= variation < 0.3:
        raise ValueError(f"variation must be in [0, 0.3), got {variation}")
    n = int(round(seconds * fps))
    phase, amplitude = cycle_phase(n, fps, GAIT_COEFFICIENTS.period, seed, variation)
    bvh = model_bvh(phase, fps, GAIT_COEFFICIENTS, amplitude)
    bvh.motion = np.round(bvh.motion, DECIMALS) + 0.0  # + 0.0: no "-0.0" in the file
    return bvh


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write the parametric sample walk as BVH.")
    parser.add_argument("--write", metavar="FILE.bvh", required=True, type=Path)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variation", type=float, default=0.05)
    args = parser.parse_args(argv)
    write_bvh(walk_bvh(args.seconds, args.fps, args.seed, args.variation), args.write)
    print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
