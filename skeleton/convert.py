"""ASF/AMC to BVH, so CMU trials can be fed to tools (and tests) that speak BVH.

One BVH joint per ASF bone, at the bone's start (= its parent's end), so the ASF bone ``b`` and
the BVH joint ``b`` rotate the same segment. The BVH forward kinematics of the result reproduces
:func:`mocapfilter.skeleton.kinematics.forward_kinematics` (a test checks it on every CMU trial).
"""

from __future__ import annotations

import numpy as np

from mocapfilter.skeleton.amc import AmcMotion
from mocapfilter.skeleton.asf import AsfSkeleton
from mocapfilter.skeleton.bvh import Bvh, BvhJoint
from mocapfilter.skeleton.kinematics import _local_rotations, _to_rad
from mocapfilter.skeleton.rotations import euler_to_matrix, matrix_to_euler

ROOT = "root"


def amc_to_bvh(skeleton: AsfSkeleton, motion: AmcMotion, fps: float,
               rotation_order: str = "ZXY") -> Bvh:
    """Convert a trial; ``rotation_order`` is the BVH channel order (``"ZXY"`` writes
    ``Zrotation Xrotation Yrotation``). Bones absent from a frame (NaN) are at rest there, as in
    the ASF forward kinematics."""
    order = rotation_order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation_order must be a permutation of XYZ, got {rotation_order!r}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    rotations = tuple(f"{axis}rotation" for axis in order)
    n = len(motion)
    translation, root_rotation = _root_motion(skeleton, motion)
    joints = {ROOT: BvhJoint(ROOT, np.asarray(skeleton.root.position, dtype=float),
                             ("Xposition", "Yposition", "Zposition", *rotations))}
    columns = [translation, _channel_values(root_rotation, order)]
    parents = skeleton.parents()
    for name in skeleton.order():
        parent = parents[name]
        bone = skeleton.bones[name]
        offset = np.zeros(3) if parent == ROOT else _bone_vector(skeleton, parent)
        end = None if skeleton.hierarchy.get(name) else _bone_vector(skeleton, name)
        joints[name] = BvhJoint(name, offset, rotations, [], end, parent)
        joints[parent].children.append(name)
        local = _local_rotations(skeleton, motion, bone.name, n)
        columns.append(_channel_values(local, order))
    motion_array = np.concatenate(columns, axis=1) if n else np.zeros((0, 3 + 3 * len(joints)))
    return Bvh(joints, ROOT, 1.0 / fps, motion_array, None)


def _bone_vector(skeleton: AsfSkeleton, name: str) -> np.ndarray:
    bone = skeleton.bones[name]
    return np.asarray(bone.direction, dtype=float) * bone.length


def _channel_values(rotation: np.ndarray, order: str) -> np.ndarray:
    """BVH channel values (deg, listed order) of rotations ``(n, 3, 3)``.

    BVH channels ``c1 c2 c3`` mean ``R = R_c1 @ R_c2 @ R_c3``: fixed-axis order ``c3 c2 c1`` in
    :mod:`mocapfilter.skeleton.rotations`, whose angles come out as (c3, c2, c1)."""
    angles = matrix_to_euler(np.asarray(rotation, dtype=float), order[::-1])
    return np.degrees(angles[..., ::-1])


def _root_motion(skeleton: AsfSkeleton, motion: AmcMotion) -> tuple[np.ndarray, np.ndarray]:
    """Root translation ``(n, 3)`` (without ``root.position``, which is the OFFSET) and world
    rotation ``(n, 3, 3)``, as :func:`mocapfilter.skeleton.kinematics.forward_kinematics` computes them."""
    n = len(motion)
    root = skeleton.root
    values = np.nan_to_num(motion.channels.get(ROOT, np.zeros((n, len(root.order)))), nan=0.0)
    order = [o.lower() for o in root.order]
    translation = np.zeros((n, 3))
    for k, axis in enumerate("xyz"):
        if f"t{axis}" in order:
            translation[:, k] = values[:, order.index(f"t{axis}")]
    by_axis = {o[1].upper(): _to_rad(values[:, k], motion.angle_unit)
               for k, o in enumerate(order) if o.startswith("r")}
    ordered = np.stack([by_axis.get(a, np.zeros(n)) for a in root.axis], axis=-1)
    c_root = euler_to_matrix(_to_rad(np.asarray(root.orientation), skeleton.units.angle),
                             root.axis)
    return translation, c_root @ euler_to_matrix(ordered, root.axis) @ c_root.T
