"""Lifting arms to 3D: back-projection, robust depth sampling, bone checks, and the real Bonn frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mocapfilter.skeleton.lift import (
    ArmLifter,
    DepthSampling,
    Intrinsics,
    arm_angles,
    joint_depth,
    percentile,
)
from mocapfilter.skeleton.pose import PoseResult
from tests.test_pose import bonn_frames, tracker

K = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098)  # Bonn colour camera
H, W = 480, 640
WALL = 3.0


def project(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    return np.array([K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy])


def render_arm(points: np.ndarray, radius: float = 6.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth image (wall at 3 m, limb as thick segments with depth interpolated along them), its
    limb mask, and the 2D keypoints of the 3D shoulder/elbow/wrist ``points``."""
    uv = np.array([project(p) for p in points])
    vs, us = np.mgrid[0:H, 0:W]
    pix = np.stack([us, vs], axis=-1).astype(float)
    depth = np.full((H, W), WALL)
    for a, b in ((0, 1), (1, 2)):
        d = uv[b] - uv[a]
        t = np.clip(((pix - uv[a]) @ d) / (d @ d), 0, 1)
        dist = np.linalg.norm(pix - (uv[a] + t[..., None] * d), axis=-1)
        z = points[a][2] + t * (points[b][2] - points[a][2])
        depth = np.where(dist <= radius, np.minimum(depth, z), depth)
    return depth.astype(np.float32), (depth < WALL).astype(np.float32), uv


def pose_of(uv: np.ndarray, mask: np.ndarray | None, vis: float = 1.0) -> PoseResult:
    landmarks = np.full((39, 2), np.nan)
    landmarks[[11, 13, 15]] = uv
    landmarks[[12, 14, 16]] = uv  # right arm mirrors the left in these synthetic frames
    return PoseResult(landmarks, np.full(39, vis), 1.0, mask, detected=True)


L_ARM = np.array([[-0.1, -0.1, 2.0], [0.18, -0.1, 2.0], [0.18, 0.15, 2.0]])  # 0.28 m, 0.25 m, 90 deg


def test_intrinsics_from_matrix() -> None:
    m = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]])
    assert Intrinsics.from_matrix(m) == K


def test_plane_at_known_depth_backprojects_exactly() -> None:
    depth = np.full((H, W), 2.0, np.float32)
    points = np.array([[0.25, -0.1, 2.0], [0.0, 0.0, 2.0], [-0.3, 0.2, 2.0]])
    for p in points:
        uv = project(p)
        z, q = joint_depth(depth, uv, [], None)
        assert z == 2.0 and q == 1.0
        assert np.allclose(K.backproject(uv, z), p, atol=1e-12)


def test_l_shaped_arm_is_90_degrees() -> None:
    depth, mask, uv = render_arm(L_ARM)
    for m in (mask, None):
        angles = arm_angles(pose_of(uv, m), depth, K, threshold=0.5)
        assert angles["left"][0] == pytest.approx(90.0, abs=0.5)
        assert angles["left"][1] == pytest.approx(1.0)
    tilted = L_ARM + [[0, 0, 0], [0, 0, 0.1], [0, 0, 0.1]]  # upper arm leaves the image plane
    depth, mask, uv = render_arm(tilted)
    arms = ArmLifter(K).lift(pose_of(uv, mask).landmarks, np.ones(39), mask, depth)
    assert arms["left"].angle == pytest.approx(90.0, abs=3.0)
    assert np.allclose(arms["left"].points, tilted, atol=0.03)


@given(st.lists(st.floats(0.3, 8.0), min_size=1, max_size=300), st.floats(0.0, 100.0))
def test_percentile_is_numpys(values: list[float], q: float) -> None:
    a = np.array(values)
    assert percentile(a, q) == np.percentile(a, q)


def test_raw_camera_depth_with_scale_lifts_as_metres_with_holes() -> None:
    depth, mask, uv = render_arm(L_ARM)
    raw = np.round(depth * 5000).astype(np.uint16)  # a Kinect-style uint16 image, 0 = no measurement
    cv2.circle(raw, tuple(int(round(c)) for c in uv[2]), 25, 0, -1)  # a hole at the wrist
    metres = raw / 5000.0
    metres[raw == 0] = np.nan
    lifted = [ArmLifter(K).lift(pose_of(uv, mask).landmarks, np.ones(39), mask, d, scale)["left"]
              for d, scale in ((raw, 1 / 5000), (metres, 1.0))]
    assert np.isfinite(lifted[0].points[:2]).all() and np.isnan(lifted[0].points[2]).all()
    np.testing.assert_allclose(lifted[0].points, lifted[1].points, rtol=1e-12)
    assert np.isnan(lifted[0].angle) and lifted[0].confidence == lifted[1].confidence == 0.0


def test_depth_hole_at_elbow_gives_nan_not_zero() -> None:
    depth, mask, uv = render_arm(L_ARM)
    cv2.circle(depth, tuple(int(round(c)) for c in uv[1]), 25, 0.0, -1)
    arms = ArmLifter(K).lift(pose_of(uv, mask).landmarks, np.ones(39), mask, depth)
    assert np.isnan(arms["left"].angle) and arms["left"].confidence == 0.0
    assert np.isnan(arms["left"].points[1]).all() and np.isfinite(arms["left"].points[0]).all()
    angle, conf = arm_angles(pose_of(uv, mask), depth, K, threshold=0.0)["left"]
    assert np.isnan(angle) and conf == 0.0


def test_keypoint_on_background_wall_is_not_lifted_to_the_wall() -> None:
    depth, mask, uv = render_arm(L_ARM)
    naive = DepthSampling(window=0, along=0.0, min_samples=1)
    for offset, masks in (([7.0, -7.0], (mask, None)), ([9.0, -9.0], (mask,))):
        off = uv.copy()
        off[1] += offset  # elbow landmark just outside the limb's outer corner: its own pixel is the wall
        assert joint_depth(depth, off[1], [off[0], off[2]], None, naive)[0] == pytest.approx(WALL)
        for m in masks:  # the mask drops the wall; near the limb the low percentile alone does too
            z, _ = joint_depth(depth, off[1], [off[0], off[2]], m)
            assert z == pytest.approx(2.0)


def test_implausible_bone_rejects_the_bad_joint() -> None:
    depth, mask, uv = render_arm(L_ARM)
    wrong = uv.copy()
    wrong[2] = uv[2] + [0.0, 60.0]  # wrist landmark well below the hand: only wall there
    arms = ArmLifter(K).lift(pose_of(wrong, None).landmarks, np.ones(39), None, depth)
    assert arms["left"].rejected == ("wrist",) and np.isnan(arms["left"].angle)
    assert np.isfinite(arms["left"].points[:2]).all() and arms["left"].confidence == 0.0


def test_bone_inconsistent_with_running_median_is_rejected() -> None:
    lifter = ArmLifter(K)
    depth, mask, uv = render_arm(L_ARM)
    for _ in range(10):
        assert lifter.lift(pose_of(uv, mask).landmarks, np.ones(39), mask, depth)["left"].rejected == ()
    long = L_ARM.copy()
    long[2] = [0.18, 0.35, 2.0]  # forearm 0.45 m: plausible alone, not for this person (0.25 m)
    depth, mask, uv = render_arm(long)
    assert lifter.lift(pose_of(uv, mask).landmarks, np.ones(39), mask, depth)["left"].rejected == ("wrist",)
    assert ArmLifter(K).lift(pose_of(uv, mask).landmarks, np.ones(39), mask, depth)["left"].rejected == ()


def test_low_visibility_below_threshold_is_nan_and_none_pose_is_missing() -> None:
    depth, mask, uv = render_arm(L_ARM)
    angle, conf = arm_angles(pose_of(uv, mask, vis=0.3), depth, K, threshold=0.5)["left"]
    assert np.isnan(angle) and conf == pytest.approx(0.3)
    angle, _ = arm_angles(pose_of(uv, mask, vis=0.3), depth, K, threshold=0.2)["left"]
    assert angle == pytest.approx(90, abs=0.5)
    assert all(np.isnan(a) and c == 0 for a, c in arm_angles(None, depth, K, 0.5).values())


def test_bonn_elbow_angles_plausible_and_depth_holes_are_gaps() -> None:
    frames = bonn_frames(60)
    t = tracker()
    lifter = ArmLifter(K)
    valid, holes, checked = [], 0, 0
    for rgb_path, depth_path in frames:
        pose = t.track(cv2.imread(str(rgb_path)))
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0
        if pose is None:
            continue
        arms = lifter.lift(pose.landmarks, pose.visibility, pose.mask, depth)
        for side, idx in (("left", (11, 13, 15)), ("right", (12, 14, 16))):
            arm = arms[side]
            uv = pose.landmarks[list(idx)]
            near = ([uv[1]], [uv[0], uv[2]], [uv[1]])
            depth_ok = all(np.isfinite(joint_depth(depth, uv[j], near[j], pose.mask)[0]) for j in range(3))
            if not depth_ok:  # no valid depth at some joint of this arm: a gap, never a number
                assert np.isnan(arm.angle) and arm.confidence == 0.0
                holes += 1
            if np.isfinite(arm.angle):
                valid.append(arm.angle)
                assert 0 < arm.confidence <= 1
            else:
                assert arm.confidence == 0.0
        # punch a hole in the depth at the left elbow: that arm must become a gap, not a guess
        if np.isfinite(arms["left"].angle):
            punched = depth.copy()
            cv2.circle(punched, tuple(int(round(c)) for c in pose.landmarks[13]), 40, 0.0, -1)
            angle, conf = arm_angles(pose, punched, K, threshold=0.0)["left"]
            assert np.isnan(angle) and conf == 0.0
            checked += 1
    assert len(valid) >= 30 and checked >= 20 and holes >= 1
    assert min(valid) >= 0 and max(valid) <= 160
    print(f"bonn: {len(valid)} valid arm angles {min(valid):.1f}-{max(valid):.1f} deg, "
          f"{holes} arms without depth, {checked} punched holes -> NaN")
