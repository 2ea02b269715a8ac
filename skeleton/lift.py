"""Lift 2D arm landmarks (shoulder, elbow, wrist) to 3D camera coordinates with a registered depth image.

A keypoint's own depth pixel often misses the limb (thin forearm, a hole, the wall behind the elbow),
so each joint's depth is a low percentile of samples from a small window around it and along the limb
towards its neighbours, restricted to the person's segmentation mask and to plausible depths. Lifted
arms are checked against plausible bone lengths and the running median of each bone. Whatever cannot
be measured is NaN with confidence 0: a gap for the downstream filter, never a zero or a guess.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mocapfilter.skeleton.angles import SIDES, flexion_from_positions

ARM_LANDMARKS = {"left": (11, 13, 15), "right": (12, 14, 16)}  # shoulder, elbow, wrist; subject's side
BONES = ("upper", "fore")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour camera (the depth image is registered to it)."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_matrix(cls, k: np.ndarray) -> Intrinsics:
        """From a 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        k = np.asarray(k, dtype=float)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))

    def backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` at depths ``(...)`` (metres along the optical axis) to camera XYZ."""
        uv = np.asarray(uv, dtype=float)
        z = np.asarray(z, dtype=float)
        x = (uv[..., 0] - self.cx) * z / self.fx
        y = (uv[..., 1] - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True)
class DepthSampling:
    """How joint depth is sampled; defaults suit a 640x480 Kinect-class sensor at 1-5 m."""

    window: int = 3  # half-width (px) of the square around the keypoint
    along: float = 0.3  # fraction of each adjacent limb segment sampled, from the keypoint
    percentile: float = 30.0  # low: the near surface of the limb, not the background behind it
    min_depth: float = 0.3
    max_depth: float = 8.0
    min_samples: int = 5  # fewer valid pixels than this: no measurement
    full_samples: int = 20  # this many valid pixels or more: full depth confidence
    mask_threshold: float = 0.5


@dataclass(frozen=True)
class BoneCheck:
    """Bone-length plausibility: absolute limits and tolerance around the running median."""

    min_length: float = 0.15
    max_length: float = 0.50
    tolerance: float = 0.35  # relative deviation from the running median allowed
    history: int = 30
    min_history: int = 5


_STRIP = np.array([-1.0, 0.0, 1.0])[:, None]  # the 3-px wide strip along a limb, across it


@lru_cache(maxsize=8)
def _window(r: int) -> tuple[np.ndarray, np.ndarray]:
    """Column and row offsets of the (2r+1)^2 square around a keypoint."""
    du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
    return du.ravel().astype(float), dv.ravel().astype(float)


@lru_cache(maxsize=256)
def _steps(n: int, along: float) -> np.ndarray:
    """``n`` evenly spaced fractions 0..along of a segment (np.linspace, cached: one per length)."""
    return np.linspace(0, along, n)


def sample_pixels(point: np.ndarray, neighbours: list[np.ndarray], shape: tuple[int, int],
                  cfg: DepthSampling) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel rows/cols (inside the image) around ``point`` and along the first ``cfg.along``
    of each segment towards a neighbour (a 3-px wide strip), without duplicates."""
    h, w = shape
    u0, v0 = float(point[0]), float(point[1])
    du, dv = _window(cfg.window)
    us = [round(u0) + du]  # round() and np.rint both round half to even
    vs = [round(v0) + dv]
    for nb in neighbours:
        if nb is None:
            continue
        d0, d1 = float(nb[0]) - u0, float(nb[1]) - v0
        length = math.hypot(d0, d1)
        if not 1 <= length < math.inf:  # also NaN: a neighbour that was not found
            continue
        t = _steps(max(2, int(cfg.along * length) + 1), cfg.along)
        us.append(np.rint(u0 + t * d0 + _STRIP * (-d1 / length)).ravel())
        vs.append(np.rint(v0 + t * d1 + _STRIP * (d0 / length)).ravel())
    u = np.concatenate(us).astype(np.int64)
    v = np.concatenate(vs).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = np.unique(v[inside] * w + u[inside])
    return flat // w, flat % w


def percentile(values: np.ndarray, q: float) -> float:
    """np.percentile(values, q) (linear method, same arithmetic) for a 1-D float64 array: a sort
    and one interpolation instead of numpy's general machinery (~10x faster for ~100 values)."""
    a = np.sort(values)
    k = q / 100.0 * (len(a) - 1)
    lo = math.floor(k)
    hi = min(lo + 1, len(a) - 1)
    t = k - lo
    low, high = float(a[lo]), float(a[hi])
    diff = high - low
    return high - diff * (1.0 - t) if t >= 0.5 else low + diff * t


def joint_depth(depth: np.ndarray, point: np.ndarray, neighbours: list[np.ndarray],
                mask: np.ndarray | None, cfg: DepthSampling = DepthSampling(),
                scale: float = 1.0) -> tuple[float, float]:
    """Robust depth (m) at a keypoint and its quality in [0, 1]; (NaN, 0) when it cannot be measured.

    ``depth`` times ``scale`` is metres: the camera's raw uint16 image (0 = no measurement falls
    below ``min_depth``) or metres with NaN holes. Only the sampled pixels are converted."""
    u, v = float(point[0]), float(point[1])
    h, w = depth.shape
    if not (0 <= u < w and 0 <= v < h):  # also NaN
        return float("nan"), 0.0
    rows, cols = sample_pixels(point, neighbours, (h, w), cfg)
    z = depth[rows, cols] * scale
    keep = (z > cfg.min_depth) & (z < cfg.max_depth)  # NaN compares False
    if mask is not None:
        keep &= mask[rows, cols] >= cfg.mask_threshold
    n = int(np.count_nonzero(keep))
    if n < cfg.min_samples:
        return float("nan"), 0.0
    return percentile(z[keep].astype(np.float64), cfg.percentile), min(1.0, n / cfg.full_samples)


@dataclass
class ArmLift:
    """One arm: elbow flexion (deg, NaN when missing), confidence in [0, 1], points (3, 3) S/E/W metres."""

    angle: float
    confidence: float
    points: np.ndarray
    rejected: tuple[str, ...] = ()


@dataclass
class ArmLifter:
    """Lifts both arms frame after frame; stateful only for the running bone-length medians."""

    intrinsics: Intrinsics
    sampling: DepthSampling = field(default_factory=DepthSampling)
    bones: BoneCheck = field(default_factory=BoneCheck)

    def __post_init__(self) -> None:
        self._history = {(s, b): deque(maxlen=self.bones.history) for s in SIDES for b in BONES}

    def bone_ok(self, side: str, bone: str, length: float) -> bool:
        """Within absolute limits and, once there is history, near the running median of this bone."""
        cfg = self.bones
        if not (cfg.min_length <= length <= cfg.max_length):
            return False
        hist = self._history[(side, bone)]
        if len(hist) < cfg.min_history:
            return True
        median = float(np.median(hist))
        return abs(length - median) <= cfg.tolerance * median

    def lift(self, landmarks: np.ndarray, visibility: np.ndarray, mask: np.ndarray | None,
             depth: np.ndarray, depth_scale: float = 1.0) -> dict[str, ArmLift]:
        """Both arms from one frame's 2D landmarks (39, 2) px, visibilities and depth image
        (``depth * depth_scale`` = metres; see :func:`joint_depth`)."""
        lifted = {}
        for side in SIDES:
            idx = ARM_LANDMARKS[side]
            uv = np.asarray(landmarks, dtype=float)[list(idx)]
            neighbours = ([uv[1]], [uv[0], uv[2]], [uv[1]])
            depth_q = [joint_depth(depth, uv[j], neighbours[j], mask, self.sampling, depth_scale)
                       for j in range(3)]
            pts = self.intrinsics.backproject(uv, np.array([d for d, _ in depth_q]))
            conf = np.array([float(visibility[i]) * q for i, (_, q) in zip(idx, depth_q, strict=True)])
            rejected = self._check_bones(side, pts)
            pts[rejected] = np.nan
            conf[rejected] = 0.0
            conf[~np.all(np.isfinite(pts), axis=1)] = 0.0
            lifted[side] = (pts, conf, tuple(("shoulder", "elbow", "wrist")[j] for j in rejected))
        both = np.stack([pts for pts, _, _ in lifted.values()])  # one angle call for both arms
        angles = flexion_from_positions(both[:, 0], both[:, 1], both[:, 2])
        out = {}
        for (side, (pts, conf, names)), angle in zip(lifted.items(), angles, strict=True):
            angle = float(angle)
            confidence = float(np.clip(conf.min(), 0.0, 1.0)) if math.isfinite(angle) else 0.0
            out[side] = ArmLift(angle, confidence, pts, names)
        return out

    def _check_bones(self, side: str, pts: np.ndarray) -> list[int]:
        """Joint indices to reject: a bad bone drops its end not shared with a good bone, two bad bones
        drop the elbow they share. Lengths that pass feed the running medians."""
        bad = {}
        for bone, (a, b) in zip(BONES, ((0, 1), (1, 2)), strict=True):
            length = float(np.linalg.norm(pts[b] - pts[a]))
            if np.isfinite(length):
                bad[bone] = not self.bone_ok(side, bone, length)
                if not bad[bone]:
                    self._history[(side, bone)].append(length)
        if bad.get("upper") and bad.get("fore"):
            return [1]
        if bad.get("upper"):
            return [0] if bad.get("fore") is False else [0, 1]
        if bad.get("fore"):
            return [2] if bad.get("upper") is False else [1, 2]
        return []


def arm_angles(pose, depth: np.ndarray, intrinsics: Intrinsics, threshold: float,
               lifter: ArmLifter | None = None, depth_scale: float = 1.0) -> dict[str, tuple[float, float]]:
    """Side -> (elbow flexion deg, confidence) for a ``PoseResult`` (or None: both arms missing).

    ``depth * depth_scale`` is metres. Confidence below ``threshold`` makes the angle NaN. Pass a
    persistent ``lifter`` to get the running-median bone check; without one only the absolute
    bone-length limits apply.
    """
    if pose is None:
        return {side: (float("nan"), 0.0) for side in SIDES}
    lifter = lifter if lifter is not None else ArmLifter(intrinsics)
    arms = lifter.lift(pose.landmarks, pose.visibility, pose.mask, depth, depth_scale)
    return {side: (arm.angle if arm.confidence >= threshold else float("nan"), arm.confidence)
            for side, arm in arms.items()}
