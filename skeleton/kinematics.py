"""Forward kinematics for ASF/AMC: world positions of every joint, vectorised over frames.

The ASF convention (Acclaim; as in the CMU viewer): a bone's ``axis`` defines its local frame C in
world coordinates at the rest pose; its motion M (the AMC dof values, rotations in dof order) acts in
that frame, so the bone's world rotation is ``W = W_parent @ C @ M @ C^-1`` and its end point is
``start + W @ (direction * length)``. Root: translation from the AMC, rotation from ``root.order``.
"""

from __future__ import annotations

import numpy as np

from mocapfilter.skeleton.amc import AmcMotion
from mocapfilter.skeleton.asf import AsfSkeleton
from mocapfilter.skeleton.rotations import euler_to_matrix


def _to_rad(values: np.ndarray, unit: str) -> np.ndarray:
    return values if unit == "rad" else np.radians(values)


def _local_rotations(skeleton: AsfSkeleton, motion: AmcMotion, name: str, n: int) -> np.ndarray:
    """``C @ M @ C^-1`` per frame, ``(n, 3, 3)``; a bone absent from the motion stays at rest."""
    bone = skeleton.bones[name]
    c = euler_to_matrix(_to_rad(np.asarray(bone.axis), skeleton.units.angle), bone.axis_order)
    rot = [(k, d[1].upper()) for k, d in enumerate(bone.dof) if d.startswith("r")]
    if not rot or name not in motion.channels:
        return np.broadcast_to(np.eye(3), (n, 3, 3))
    values = np.nan_to_num(motion.channels[name], nan=0.0)
    angles = _to_rad(values[:, [k for k, _ in rot]], motion.angle_unit)
    m = euler_to_matrix(angles, "".join(axis for _, axis in rot))
    return c @ m @ c.T


def forward_kinematics(skeleton: AsfSkeleton, motion: AmcMotion) -> dict[str, np.ndarray]:
    """World position ``(n, 3)`` of the end of every bone, plus ``"root"``, in ASF length units.

    A bone's start is its parent's end, so e.g. the elbow is the end of ``lhumerus`` and the wrist
    the end of ``lradius``. Frames where a bone is absent use its rest pose.
    """
    n = len(motion)
    root = skeleton.root
    values = motion.channels.get("root", np.zeros((n, len(root.order))))
    values = np.nan_to_num(values, nan=0.0)
    order = [o.lower() for o in root.order]
    trans = np.zeros((n, 3))
    for k, axis in enumerate("xyz"):
        if f"t{axis}" in order:
            trans[:, k] = values[:, order.index(f"t{axis}")]
    trans = trans + np.asarray(root.position)
    rot_axes = [o[1].upper() for o in order if o.startswith("r")]
    angles = _to_rad(values[:, [order.index(o) for o in order if o.startswith("r")]],
                     motion.angle_unit)
    c_root = euler_to_matrix(_to_rad(np.asarray(root.orientation), skeleton.units.angle),
                             root.axis)
    # The root's rotation channels are applied in root.axis order (the ASF 'axis' of the root).
    by_axis = {a: angles[:, i] for i, a in enumerate(rot_axes)}
    ordered = np.stack([by_axis.get(a, np.zeros(n)) for a in root.axis], axis=-1)
    world = {"root": c_root @ euler_to_matrix(ordered, root.axis) @ c_root.T}
    positions = {"root": trans}
    parents = skeleton.parents()
    for name in skeleton.order():
        parent = parents[name]
        bone = skeleton.bones[name]
        w = world[parent] @ _local_rotations(skeleton, motion, name, n)
        world[name] = w
        positions[name] = positions[parent] + w @ (bone.direction * bone.length)
    return positions
