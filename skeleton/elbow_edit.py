"""Writing elbow flexion back into a BVH: change only the elbow joint, keep the forearm's plane.

The flexion of a BVH arm depends only on the elbow joint's local rotation L: it is the angle between
the elbow's OFFSET (upper arm, in the shoulder joint's frame) and L applied to the wrist's OFFSET
(forearm). Rotating L about the normal of the plane of those two vectors changes the flexion by
exactly that angle and nothing else (twist and plane are kept); every other channel stays as it is.
"""

from __future__ import annotations

import numpy as np

from mocapfilter.skeleton.bvh import Bvh, find_arm
from mocapfilter.skeleton.rotations import euler_to_matrix, matrix_to_euler

_PERPENDICULAR_FALLBACKS = (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]))


def _rotation_order(channels: tuple[str, ...]) -> tuple[list[int], str]:
    """Motion-column offsets of the rotation channels and their fixed-axis order string.

    BVH multiplies rotation channels in listed order (R = R_c1 R_c2 R_c3), which in the fixed-axes
    convention of :mod:`mocapfilter.skeleton.rotations` is the listed axes read backwards.
    """
    index = [k for k, c in enumerate(channels) if c.endswith("rotation")]
    return index, "".join(channels[k][0] for k in index)[::-1]


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations ``(n, 3, 3)`` about unit axes ``(n, 3)`` by ``angle`` (rad)."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    k = np.zeros((len(axis), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 0] = -z, y, z
    k[:, 1, 2], k[:, 2, 0], k[:, 2, 1] = -x, -y, x
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def set_elbow(bvh: Bvh, side: str, flexion_deg: np.ndarray,
              arm: tuple[str, str, str] | None = None) -> None:
    """Set one arm's elbow flexion (degrees, per frame) in place; raises ValueError if impossible.

    ``arm`` names the (shoulder, elbow, wrist) joints; default: :func:`find_arm`."""
    arm = arm or find_arm(bvh, side)
    if arm is None:
        raise ValueError(f"the BVH has no {side} arm (shoulder, elbow and wrist joints)")
    shoulder, elbow, wrist = arm
    joint = bvh.joints[elbow]
    if joint.parent != shoulder or bvh.joints[wrist].parent != elbow:
        raise ValueError(f"{side} arm: {shoulder} -> {elbow} -> {wrist} are not parent and child")
    index, order = _rotation_order(joint.channels)
    if len(index) != 3 or len(set(order)) != 3:
        raise ValueError(f"{elbow} needs three rotation channels to take a new flexion, "
                         f"has {joint.channels}")
    cols = bvh.channel_index(elbow)
    angles = np.radians(bvh.motion[:, [cols.start + k for k in index]])
    local = euler_to_matrix(angles[:, ::-1], order)  # channels listed c1 c2 c3 -> order c3 c2 c1
    upper = np.asarray(joint.offset, dtype=float)
    fore = local @ np.asarray(bvh.joints[wrist].offset, dtype=float)
    normal = np.cross(upper, fore)
    norm = np.linalg.norm(normal, axis=1)
    straight = norm < 1e-9 * np.linalg.norm(upper) * np.linalg.norm(fore, axis=1)
    if np.any(straight):  # a straight arm has no plane: bend it in any plane through the upper arm
        fallback = next(f for f in _PERPENDICULAR_FALLBACKS if np.linalg.norm(np.cross(upper, f)) > 0)
        normal[straight] = np.cross(upper, fallback)
        norm[straight] = np.linalg.norm(normal[straight], axis=1)
    current = np.arctan2(norm, fore @ upper)
    delta = np.radians(np.asarray(flexion_deg, dtype=float)) - current
    new_local = _rodrigues(normal / norm[:, None], delta) @ local
    new_angles = matrix_to_euler(new_local, order)[:, ::-1]
    for k, col in enumerate(index):
        bvh.motion[:, cols.start + col] = np.degrees(new_angles[:, k])

