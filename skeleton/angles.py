"""Elbow flexion in degrees, 0 = straight arm (the T-pose), from AMC channels or 3D positions."""

from __future__ import annotations

import numpy as np

from mocapfilter.skeleton.amc import AmcMotion
from mocapfilter.skeleton.asf import AsfSkeleton

SIDES = ("left", "right")
ELBOW_BONE = {"left": "lradius", "right": "rradius"}  # CMU/ASF bone whose rx is the elbow
# deg: what an elbow measurement can be. Outside it (a sensor glitch, 1e300, 1000 deg) a sample is
# not data but a missing sample, counted, so one bad value never bends a cleaned curve.
PLAUSIBLE_RANGE = (-30.0, 200.0)


def drop_implausible(values: np.ndarray) -> tuple[np.ndarray, int]:
    """``values`` with every sample outside PLAUSIBLE_RANGE (infinities included) made NaN, and
    how many were; NaN stays NaN and is not counted (it already is a missing sample)."""
    x = np.array(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isnan(x) & ~((x >= PLAUSIBLE_RANGE[0]) & (x <= PLAUSIBLE_RANGE[1]))
    x[bad] = np.nan
    return x, int(bad.sum())


def flexion_from_positions(shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    """Angle (deg) between upper arm (shoulder->elbow) and forearm (elbow->wrist), ``(..., 3)`` in.

    0 when the arm is straight. Uses atan2(|a x b|, a . b), exact near 0 where arccos is not.
    Any NaN coordinate, or a zero-length segment, gives NaN (a missing sample, not a guess).
    """
    upper = np.asarray(elbow, dtype=float) - np.asarray(shoulder, dtype=float)
    fore = np.asarray(wrist, dtype=float) - np.asarray(elbow, dtype=float)
    cross = np.linalg.norm(np.cross(upper, fore), axis=-1)
    dot = np.sum(upper * fore, axis=-1)
    with np.errstate(invalid="ignore"):
        angle = np.degrees(np.arctan2(cross, dot))
    degenerate = (np.linalg.norm(upper, axis=-1) == 0) | (np.linalg.norm(fore, axis=-1) == 0)
    return np.where(degenerate, np.nan, angle)


def elbows_from_amc(motion: AmcMotion, skeleton: AsfSkeleton | None = None) -> dict[str, np.ndarray]:
    """Left and right elbow flexion (deg) from the ``rx`` of ``lradius``/``rradius``.

    A side whose bone is absent from the file, or from a frame, is NaN there.
    """
    out: dict[str, np.ndarray] = {}
    for side in SIDES:
        bone = ELBOW_BONE[side]
        if bone not in motion.channels:
            out[side] = np.full(len(motion), np.nan)
            continue
        index = 0
        if skeleton is not None and bone in skeleton.bones:
            dof = skeleton.bones[bone].dof
            index = dof.index("rx") if "rx" in dof else 0
        out[side] = motion.degrees(bone)[:, index].copy()
    return out


def elbows_from_asf_positions(positions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Elbow flexion from ASF forward-kinematics positions (bone ends: clavicle, humerus, radius)."""
    out = {}
    for side, p in (("left", "l"), ("right", "r")):
        out[side] = flexion_from_positions(positions[f"{p}clavicle"], positions[f"{p}humerus"],
                                           positions[f"{p}radius"])
    return out
