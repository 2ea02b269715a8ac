"""BlazePose pipeline: pure math (anchors, decoding, NMS, ROI, affine crops) and the real Bonn frames."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from mocapfilter.skeleton import pose
from mocapfilter.skeleton.pose import (
    Roi,
    apply_affine,
    crop,
    crop_to_image_matrix,
    decode_detections,
    letterbox_roi,
    roi_from_points,
    ssd_anchors,
    weighted_nms,
)

BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"


def test_anchors_count_and_layout() -> None:
    anchors = ssd_anchors()
    assert anchors.shape == (2254, 2)  # 28*28*2 + 14*14*2 + 7*7*6
    assert np.allclose(anchors[0], anchors[1]) and np.allclose(anchors[0], [0.5 / 28, 0.5 / 28])
    assert np.allclose(anchors[2], [1.5 / 28, 0.5 / 28])
    assert np.allclose(anchors[1568], [0.5 / 14, 0.5 / 14])
    assert np.allclose(anchors[-1], [6.5 / 7, 6.5 / 7])
    assert (anchors > 0).all() and (anchors < 1).all()


def test_decode_offsets_relative_to_anchor_and_threshold() -> None:
    anchors = ssd_anchors()
    raw = np.zeros((1, 2254, 12))
    scores = np.full((1, 2254, 1), -10.0)
    raw[0, 5] = [22.4, -11.2, 44.8, 22.4] + [0, 0, 11.2, 0, 0, 0, 0, 0]
    scores[0, 5] = 3.0
    dets, s = decode_detections(raw, scores, anchors)
    assert dets.shape == (1, 12) and s[0] == pytest.approx(1 / (1 + math.exp(-3)))
    cx, cy = anchors[5] + [0.1, -0.05]
    assert np.allclose(dets[0, :4], [cx - 0.1, cy - 0.05, cx + 0.1, cy + 0.05])
    assert np.allclose(dets[0, 4:6], anchors[5])
    assert np.allclose(dets[0, 6:8], anchors[5] + [0.05, 0])


def test_weighted_nms_merges_overlaps_and_keeps_separate() -> None:
    dets = np.zeros((3, 12))
    dets[0, :4] = [0.1, 0.1, 0.5, 0.5]
    dets[1, :4] = [0.12, 0.1, 0.52, 0.5]  # IoU ~0.9 with the first
    dets[2, :4] = [0.6, 0.6, 0.9, 0.9]
    dets[:, 4] = [1.0, 2.0, 5.0]
    scores = np.array([0.9, 0.6, 0.95])
    out, s = weighted_nms(dets, scores)
    assert np.allclose(s, [0.95, 0.9])
    assert np.allclose(out[0, :4], [0.6, 0.6, 0.9, 0.9])
    assert out[1, 0] == pytest.approx((0.1 * 0.9 + 0.12 * 0.6) / 1.5)
    assert out[1, 4] == pytest.approx((1.0 * 0.9 + 2.0 * 0.6) / 1.5)
    empty, es = weighted_nms(np.zeros((0, 12)), np.zeros(0))
    assert empty.shape == (0, 12) and es.shape == (0,)


def test_roi_rotation_conventions() -> None:
    up = roi_from_points(np.array([100.0, 200.0]), np.array([100.0, 120.0]))  # head straight up
    assert up.rotation == pytest.approx(0.0) and up.size == pytest.approx(2 * 80 * 1.25)
    right = roi_from_points(np.array([100.0, 200.0]), np.array([180.0, 200.0]))
    assert right.rotation == pytest.approx(math.pi / 2)
    down = roi_from_points(np.array([100.0, 200.0]), np.array([100.0, 280.0]))
    assert abs(down.rotation) == pytest.approx(math.pi)


@given(st.floats(-math.pi, math.pi), st.floats(20, 300))
@example(-2.1953125, 295.0)  # 1e-5 px off in float32: failed CI at atol 1e-6
def test_roi_crop_puts_end_point_straight_up(angle: float, dist: float) -> None:
    centre = np.array([320.0, 240.0])
    end = centre + dist * np.array([math.cos(angle), math.sin(angle)])
    roi = roi_from_points(centre, end)
    m = crop_to_image_matrix(roi, 256)
    assert np.allclose(apply_affine(m, [128, 128]), centre)
    # cv2.getAffineTransform works in float32: ~1e-7 of a 300-px distance is 3e-5 px
    assert np.allclose(apply_affine(m, [128, 128 - 128 / 1.25]), end, atol=1e-4)


def test_letterbox_is_corner_aligned_with_zero_border() -> None:
    img = np.full((480, 640, 3), 200, np.uint8)
    patch, m = crop(img, letterbox_roi(640, 480), 224, cv2.BORDER_CONSTANT)
    assert np.allclose(apply_affine(m, [0, 28]), [0, 0])
    assert np.allclose(apply_affine(m, [224, 196]), [640, 480])
    assert (patch[:27] == 0).all() and (patch[-27:] == 0).all() and (patch[30:190] == 200).all()


def test_crop_replicates_border_and_samples_roi() -> None:
    img = np.zeros((100, 100, 3), np.uint8)
    img[:, 50:] = 255
    patch, _ = crop(img, Roi(50.0, 50.0, 40.0, 0.0), 40, cv2.BORDER_REPLICATE)
    assert (patch[:, :19] == 0).all() and (patch[:, 21:] == 255).all()
    rotated, _ = crop(img, Roi(50.0, 50.0, 40.0, math.pi), 40, cv2.BORDER_REPLICATE)
    assert (rotated[:, :19] == 255).all() and (rotated[:, 21:] == 0).all()
    edge, _ = crop(img, Roi(95.0, 50.0, 40.0, 0.0), 40, cv2.BORDER_REPLICATE)
    assert (edge[:, 10:] == 255).all()  # beyond the image: the edge column repeated, not black


def test_model_dir_prefers_repo_and_needs_opt_in_for_shared(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(pose, "REPO_MODEL_DIR", tmp_path / "missing")
    monkeypatch.setattr(pose, "SHARED_MODEL_DIR", tmp_path)
    for name in (pose.DETECTOR_FILE, pose.LANDMARK_FILE):
        (tmp_path / name).write_bytes(b"")
    with pytest.raises(FileNotFoundError):
        pose.find_model_dir()
    assert pose.find_model_dir(allow_shared=True) == tmp_path
    monkeypatch.setattr(pose, "REPO_MODEL_DIR", tmp_path)
    assert pose.find_model_dir() == tmp_path


def bonn_frames(limit: int | None = None) -> list[tuple[Path, Path]]:
    """(rgb, depth) paths of the Bonn excerpt in time order; skips when the shared data is absent."""
    assoc = BONN / "associations.txt"
    if not assoc.exists():
        pytest.skip(f"{BONN} is absent: the shared data folder is not beside this clone")
    pairs = [line.split() for line in assoc.read_text().splitlines() if line and not line.startswith("#")]
    return [(BONN / p[1], BONN / p[3]) for p in pairs[:limit]]


def tracker(**kwargs) -> pose.PoseTracker:
    """Tracker on the product models, or the shared reference conversions during development."""
    try:
        directory = pose.find_model_dir(allow_shared=True)
    except FileNotFoundError:
        pytest.skip("no pose models in models/pose or ../shared/models/pose")
    return pose.PoseTracker(model_dir=directory, **kwargs)


def test_bonn_people_found_and_tracking_spares_the_detector() -> None:
    frames = bonn_frames()
    t = tracker(with_mask=False)
    results = [t.track(cv2.imread(str(rgb))) for rgb, _ in frames]
    found = [r for r in results if r is not None]
    assert len(found) >= 0.8 * len(frames)
    assert t.detector_runs <= 0.2 * len(frames)
    assert sum(r.detected for r in found) <= t.detector_runs
    assert results[0] is not None and results[0].detected
    for r in found:
        assert r.landmarks.shape == (39, 2) and r.visibility.shape == (39,)
        assert ((r.visibility >= 0) & (r.visibility <= 1)).all() and 0.5 <= r.presence <= 1
        assert r.mask is None
        # shoulders lie inside the image for these whole-body views
        assert ((r.landmarks[[11, 12]] > -50) & (r.landmarks[[11, 12]] < 700)).all()
    assert set(t.timings) == {"detector", "landmark", "total"}


def test_shipped_landmark_model_is_the_full_one_with_a_half_resolution_mask() -> None:
    """Same landmarks bit for bit as the plain conversion, a 128-px mask that agrees with its
    256-px one in image space (IoU at 0.5), on real frames through the whole tracker."""
    frames = bonn_frames(40)[::4]
    fast, full = tracker(), tracker(landmark_file=pose.FULL_LANDMARK_FILE)
    ious = []
    for rgb, _ in frames:
        image = cv2.imread(str(rgb))
        a, b = fast.track(image), full.track(image)
        assert (a is None) == (b is None)
        if a is None:
            continue
        assert np.array_equal(a.landmarks, b.landmarks) and np.array_equal(a.visibility, b.visibility)
        assert a.mask.shape == b.mask.shape == image.shape[:2]
        ma, mb = a.mask >= 0.5, b.mask >= 0.5
        ious.append((ma & mb).sum() / (ma | mb).sum())
    assert len(ious) >= 8 and min(ious) >= 0.85


@pytest.mark.train  # the tool needs onnx: the training step runs it
def test_the_tool_derives_the_shipped_file_byte_for_byte(tmp_path: Path) -> None:
    import importlib.util

    import onnx

    tool = Path(__file__).resolve().parents[1] / "tools" / "convert_blazepose.py"
    spec = importlib.util.spec_from_file_location("convert_blazepose", tool)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    shipped = pose.REPO_MODEL_DIR / pose.LANDMARK_FILE
    derived = module.half_resolution_segmentation(onnx.load(pose.REPO_MODEL_DIR / pose.FULL_LANDMARK_FILE))
    onnx.save(derived, tmp_path / "derived.onnx")
    assert (tmp_path / "derived.onnx").read_bytes() == shipped.read_bytes()
    seg = next(o for o in derived.graph.output if o.name == "Identity_2")
    assert [d.dim_value for d in seg.type.tensor_type.shape.dim] == [1, 128, 128, 1]
