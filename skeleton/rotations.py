"""Rotation matrices from Euler angles and back, vectorised over frames.

Convention (the one of ASF/AMC and BVH): an order string such as ``"XYZ"`` lists rotations about
fixed axes applied in that order to column vectors, so ``R = R_Z @ R_Y @ R_X`` for ``"XYZ"``.
Equivalently the order read backwards is the intrinsic order, which is how BVH lists its channels:
BVH channels ``Zrotation Xrotation Yrotation`` mean ``R = R_Z @ R_X @ R_Y``, i.e. order ``"YXZ"``.
"""

from __future__ import annotations

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about one principal axis by ``angle_rad`` (any shape)."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    i = _AXES[axis.upper()]
    if i == 0:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif i == 1:
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Compose rotations about fixed axes in ``order`` (first letter applied first).

    ``angles_rad[..., k]`` is the angle about axis ``order[k]``; ``order`` may name fewer than three
    axes (a bone with only ``rx`` has order ``"X"``). Returns ``(..., 3, 3)``.
    """
    a = np.asarray(angles_rad, dtype=float)
    result = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(order):
        result = axis_rotation(axis, a[..., k]) @ result
    return result


def matrix_to_euler(m: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` for a three-axis ``order`` with distinct axes.

    Returns angles in radians, ``(..., 3)``, the middle angle in [-pi/2, pi/2].
    """
    m = np.asarray(m, dtype=float)
    i, j, k = (_AXES[c] for c in order.upper())
    if len({i, j, k}) != 3:
        raise ValueError(f"order {order!r} must name three distinct axes")
    # R = R_k(c) R_j(b) R_i(a). Parity: +1 when (i, j, k) is a cyclic permutation of (0, 1, 2).
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    sb = np.clip(-parity * m[..., k, i], -1.0, 1.0)
    b = np.arcsin(sb)
    a = np.arctan2(parity * m[..., k, j], m[..., k, k])
    c = np.arctan2(parity * m[..., j, i], m[..., i, i])
    # Gimbal lock (cos b ~ 0): only a + c or a - c is defined; take c = 0 and solve R_i(a) exactly.
    locked = np.abs(sb) > 1.0 - 1e-12
    if np.any(locked):
        rest = np.swapaxes(axis_rotation(order[1], b), -1, -2) @ m  # = R_i(a) where c = 0
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        a = np.where(locked, np.arctan2(rest[..., i2, i1], rest[..., i1, i1]), a)
        c = np.where(locked, 0.0, c)
    return np.stack([a, b, c], axis=-1)
