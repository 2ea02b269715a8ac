"""The OAK camera source: real depthai host-only Sync pipeline fed with a real RGB-D pair, the
no-device error path, and a hardware check that only runs with a camera connected."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from mocapfilter.daemon import camera
from mocapfilter.daemon.camera import CameraError, CameraSource
from mocapfilter.replay.frames import SourceEvent
from mocapfilter.replay.graph import DEPTH, RGB, GraphSource, NewestFrames, PairConsumer, angles_from_pair
from mocapfilter.replay.rgbd_import import import_rgbd
from mocapfilter.replay.session_source import SessionGraph, host_sync, img_frame
from mocapfilter.skeleton import pose
from mocapfilter.skeleton.lift import ArmLifter, Intrinsics

dai = camera.dai
BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"
BONN_INTRINSICS = Intrinsics(fx=542.822841, fy=542.576870, cx=315.593520, cy=237.756098)
BONN_DEPTH_SCALE = 1.0 / 5000.0
FRAMES = 3


def devices() -> list:
    return list(dai.Device.getAllAvailableDevices())


@pytest.fixture(scope="module")
def tracker() -> pose.PoseTracker:
    try:
        directory = pose.find_model_dir(allow_shared=True)
    except FileNotFoundError:
        pytest.skip("no pose models in models/pose or ../shared/models/pose")
    return pose.PoseTracker(model_dir=directory)


@pytest.fixture(scope="module")
def bonn_pairs() -> list[tuple[float, np.ndarray, np.ndarray]]:
    """A few (timestamp, BGR uint8, depth uint16) pairs from the middle of the sequence."""
    assoc = BONN / "associations.txt"
    if not assoc.exists():
        pytest.skip(f"{BONN} is absent: the shared data folder is not beside this clone")
    rows = [line.split() for line in assoc.read_text().splitlines() if line and not line.startswith("#")]
    mid = len(rows) // 2
    pairs = []
    for stamp, rgb_file, _, depth_file in rows[mid:mid + FRAMES]:
        rgb = cv2.imread(str(BONN / rgb_file), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(BONN / depth_file), cv2.IMREAD_UNCHANGED)
        assert rgb is not None and depth is not None and depth.dtype == np.uint16
        pairs.append((float(stamp), rgb, depth))
    return pairs


def sync_groups(pairs: list[tuple[int, timedelta, np.ndarray, np.ndarray]]) -> list:
    """Send each (seq, time, rgb, depth) through a real host-run Sync node; the MessageGroups out."""
    groups = []
    p, q_rgb, q_depth, out = host_sync(max_size=16)
    try:
        for seq, stamp, rgb, depth in pairs:
            q_rgb.send(img_frame(rgb, dai.ImgFrame.Type.BGR888i, seq, stamp.total_seconds()))
            q_depth.send(img_frame(depth, dai.ImgFrame.Type.RAW16, seq, stamp.total_seconds()))
            group = out.get(timedelta(seconds=5))
            assert group is not None, f"Sync produced no group for frame {seq}"
            groups.append(group)
    finally:
        p.stop()
        p.wait()
    return groups


def check_frame(frame, seq: int, stamp: float) -> None:
    assert frame.seq == seq
    assert frame.capture_time == pytest.approx(stamp, abs=1e-6)
    for angle, conf in ((frame.left, frame.left_confidence), (frame.right, frame.right_confidence)):
        assert 0.0 <= conf <= 1.0
        if math.isnan(angle):
            assert conf == 0.0
        else:
            assert 0.0 <= angle <= 160.0


def test_sync_pipeline_to_raw_frames(bonn_pairs, tracker) -> None:
    t0 = bonn_pairs[0][0]
    sent = [(100 + i, timedelta(seconds=stamp - t0 + 1.0), rgb, depth)
            for i, (stamp, rgb, depth) in enumerate(bonn_pairs)]
    groups = sync_groups(sent)
    consumer = PairConsumer(BONN_INTRINSICS, tracker, ArmLifter(BONN_INTRINSICS), threshold=0.5,
                            depth_scale_m=BONN_DEPTH_SCALE)
    frames = []
    for group, (seq, stamp, rgb, depth) in zip(groups, sent, strict=True):
        assert sorted(group.getMessageNames()) == [DEPTH, RGB]
        assert np.array_equal(group[RGB].getCvFrame(), rgb)
        assert np.array_equal(group[DEPTH].getFrame(), depth)
        frames.append(consumer(group))
        check_frame(frames[-1], seq, stamp.total_seconds())
    assert consumer.failures == 0
    # this stretch of the sequence shows an arm: the whole path really measures, not only NaN
    assert any(math.isfinite(f.left) or math.isfinite(f.right) for f in frames)

    # the pure step gives the same angles from the arrays directly
    tracker.reset()
    _, _, rgb, depth = sent[0]
    direct = angles_from_pair(rgb, depth, BONN_DEPTH_SCALE, BONN_INTRINSICS, tracker, None, 0.5)
    for angle, conf in ((direct.left, direct.left_confidence), (direct.right, direct.right_confidence)):
        assert (math.isnan(angle) and conf == 0.0) or (0.0 <= angle <= 160.0 and 0.0 <= conf <= 1.0)


def test_zero_depth_gives_missing_angles(bonn_pairs, tracker) -> None:
    _, rgb, depth = bonn_pairs[0]
    groups = sync_groups([(5, timedelta(seconds=2.5), rgb, np.zeros_like(depth))])
    frame = PairConsumer(BONN_INTRINSICS, tracker, depth_scale_m=BONN_DEPTH_SCALE)(groups[0])
    assert frame.seq == 5 and frame.capture_time == pytest.approx(2.5)
    assert math.isnan(frame.left) and math.isnan(frame.right)
    assert frame.left_confidence == 0.0 and frame.right_confidence == 0.0


def test_bad_group_is_a_missing_sample_not_an_exception(bonn_pairs, tracker) -> None:
    _, rgb, depth = bonn_pairs[0]
    # depth at the wrong size: not registered to the colour image
    groups = sync_groups([(9, timedelta(seconds=3.0), rgb, depth[: depth.shape[0] // 2])])
    consumer = PairConsumer(BONN_INTRINSICS, tracker, depth_scale_m=BONN_DEPTH_SCALE)
    frame = consumer(groups[0])
    assert (frame.seq, frame.left_confidence, frame.right_confidence) == (9, 0.0, 0.0)
    assert math.isnan(frame.left) and math.isnan(frame.right)
    # not even a MessageGroup
    frame = consumer(object())
    assert frame.seq == 10 and math.isnan(frame.left) and frame.left_confidence == 0.0
    assert consumer.failures == 2


def test_no_device_raises_camera_error_quickly(monkeypatch) -> None:
    if devices():
        pytest.skip("an OAK camera is connected")
    monkeypatch.setenv("DEPTHAI_SEARCH_TIMEOUT", "500")
    start = time.monotonic()
    with pytest.raises(CameraError, match=r"no OAK camera found \(depthai: .+\): connect one"):
        next(CameraSource(fps=30.0).frames(threading.Event()))
    assert time.monotonic() - start < 10.0


@pytest.mark.parametrize(("user", "expected"), [(None, "0"), ("1", "1")])
def test_telemetry_off_unless_the_user_set_it(user, expected) -> None:
    env = {k: v for k, v in os.environ.items() if k != "DEPTHAI_TELEMETRY"}
    if user is not None:
        env["DEPTHAI_TELEMETRY"] = user
    code = "import os, daemon.camera; print(os.environ['DEPTHAI_TELEMETRY'])"
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                            timeout=60, cwd=Path(__file__).resolve().parents[1], check=True)
    assert result.stdout.strip().splitlines()[-1] == expected


def test_hardware_camera_rate_depth_and_intrinsics() -> None:
    """With a camera: the product's device graph gives 30 fps, uint16 depth at the colour size, and
    intrinsics (read from the calibration) that match the colour frames' own transformation."""
    if not devices():
        pytest.skip("no OAK camera connected")
    width, height, fps = 640, 480, 30.0
    graph = camera.DeviceGraph(fps, width, height)
    stamps = []
    try:
        deadline = time.monotonic() + 10.0
        while len(stamps) < 90 and time.monotonic() < deadline:
            group = graph.next_group(timedelta(seconds=1))
            if group is None:
                continue
            rgb, depth = group[RGB].getCvFrame(), group[DEPTH].getFrame()
            assert rgb.shape == (height, width, 3)
            assert depth.dtype == np.uint16 and depth.shape == (height, width)
            stamps.append(group[RGB].getTimestamp().total_seconds())
            own = np.asarray(group[RGB].getTransformation().getIntrinsicMatrix())
    finally:
        graph.close()
    assert len(stamps) >= 30
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert rate == pytest.approx(fps, rel=0.15)
    k = graph.intrinsics
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [own[0, 0], own[1, 1], own[0, 2], own[1, 2]],
                               rtol=0.01)


def test_config_depth_presets_are_depthais_own() -> None:
    from mocapfilter.daemon.config import DEPTH_PRESETS

    assert set(DEPTH_PRESETS) == set(dai.node.StereoDepth.PresetMode.__members__)


def test_bad_depth_preset_or_alignment_is_refused_before_any_device_search() -> None:
    with pytest.raises(ValueError, match="depth_preset must be one of"):
        CameraSource(depth_preset="SHARP")
    with pytest.raises(ValueError, match="align one of"):
        CameraSource(align="magic")


def test_newest_frames_takes_the_newest_group_and_counts_what_it_passed_over(bonn_pairs) -> None:
    """A real host Sync's output queue, filled faster than it is read, as a slow host finds the
    device's: each read gives the newest group; every sequence number not handed out is counted."""
    _, rgb, depth = bonn_pairs[0]
    p, q_rgb, q_depth, out = host_sync(max_size=16)
    try:
        frames = NewestFrames(out)

        def send(seqs: list[int]) -> None:
            for seq in seqs:
                q_rgb.send(img_frame(rgb, dai.ImgFrame.Type.BGR888i, seq, 1 + seq / 30))
                q_depth.send(img_frame(depth, dai.ImgFrame.Type.RAW16, seq, 1 + seq / 30))
            deadline = time.monotonic() + 5
            while frames.queue.getSize() < len(seqs) and time.monotonic() < deadline:
                time.sleep(0.01)

        read = []
        for batch in ([0, 1, 2, 3, 4], [5, 6], [9], [10]):  # 7 and 8 never came (the device dropped them)
            send(batch)
            group = frames.get(timedelta(seconds=5))
            read.append((group[RGB].getSequenceNum(), frames.skipped))
        assert frames.get(timedelta(milliseconds=50)) is None
    finally:
        p.stop()
        p.wait()
    assert read == [(4, 4), (6, 5), (9, 7), (10, 7)]


def test_a_path_slower_than_the_frames_skips_to_the_newest_and_says_so(tmp_path) -> None:
    """The Bonn excerpt replayed at its recorded 30 fps as the camera would deliver it, read by a
    consumer that takes 100 ms per frame: frames are skipped (seq jumps: missing samples) and
    source.behind events say how many in all."""
    if not (BONN / "associations.txt").exists():
        pytest.skip(f"{BONN} is absent: the shared data folder is not beside this clone")
    try:
        model_dir = str(pose.find_model_dir(allow_shared=True))
    except FileNotFoundError:
        pytest.skip("no pose models in models/pose or ../shared/models/pose")
    session = tmp_path / "bonn.mcap"
    import_rgbd(BONN, session, BONN_INTRINSICS)
    source = GraphSource(lambda: SessionGraph(session, drop_late=True), "bonn", 30.0, model_dir=model_dir)
    stop = threading.Event()
    frames, events = [], []
    for item in source.frames(stop):
        (events if isinstance(item, SourceEvent) else frames).append(item)
        if isinstance(item, SourceEvent):
            continue
        time.sleep(0.1)
        if len(frames) >= 12:
            stop.set()
    seqs = [f.seq for f in frames]
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert seqs == sorted(set(seqs)) and gaps >= 12  # at 100 ms a frame, about 2 of 3 are skipped
    assert events and {e.name for e in events} == {"source.behind"}
    total = int(re.search(r"\((\d+) in all\)", events[-1].detail).group(1))
    assert total == gaps  # stopped: the last event says what was not said yet
    assert "the newest frame is taken, the skipped ones are missing samples" in events[-1].detail
