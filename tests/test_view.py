"""``mocapfilter view``: a real Foxglove WebSocket client (tests/test_foxglove.py's) receives every
frame of a short real RGB-D session (the first Bonn frames): the colour image, the arms' keypoints
where the pose model puts them, and raw + cleaned angles equal to what the daemon publishes when it
replays the same session."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the foxglove extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="websockets (the dev extra) is not installed")

from mocapfilter.daemon.cli import main  # noqa: E402
from mocapfilter.daemon.plugins import load_plugin  # noqa: E402
from mocapfilter.daemon.plugins.foxglove import (  # noqa: E402
    TOPIC_ANGLES_CLEAN,
)
from mocapfilter.daemon.view import (  # noqa: E402
    TOPIC_IMAGE,
    TOPIC_KEYPOINTS,
    SessionView,
    arm_keypoints,
    serve_view,
)
from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.replay.rgbd_import import associations  # noqa: E402
from mocapfilter.replay.session import SessionInfo, SessionReader, SessionWriter  # noqa: E402
from mocapfilter.skeleton.errors import MocapFormatError  # noqa: E402
from mocapfilter.skeleton.lift import Intrinsics  # noqa: E402
from mocapfilter.skeleton.pose import PoseTracker  # noqa: E402
from tests.conftest import SHARED, need  # noqa: E402
from tests.daemonkit import replay_to_plugins  # noqa: E402
from tests.test_foxglove import Client  # noqa: E402

BONN = SHARED / "data" / "rgbd" / "bonn_crowd"
INTRINSICS = Intrinsics(fx=542.822841, fy=542.576870, cx=315.593520, cy=237.756098)
FRAMES = 12


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """The first Bonn frames as a live recording writes them (JPEG colour, 30 fps)."""
    path = tmp_path_factory.mktemp("view") / "bonn12.mcap"
    with SessionWriter(path, SessionInfo(640, 480, 30.0, 1 / 5000, INTRINSICS, "test")) as w:
        for i, pair in enumerate(associations(need(BONN))[:FRAMES]):
            w.write(i, pair.time, cv2.imread(str(pair.rgb)),
                    cv2.imread(str(pair.depth), cv2.IMREAD_UNCHANGED))
    return path


def test_a_client_gets_every_frames_image_keypoints_and_angles(session):
    view = SessionView(session, load_model("default"), port=0)
    client = Client(view.port, channels=5, last=TOPIC_IMAGE)
    shown = threading.Thread(target=serve_view,
                             args=(view, threading.Event(), False, lambda line: None))
    shown.start()
    try:
        assert client.subscribed.wait(10), "the server never advertised its channels"
        shown.join(60)
        assert not shown.is_alive()
    finally:
        client.stop.set()
        client.thread.join(5)
    assert view.report.frames == view.report.cleaned == FRAMES
    advertised = {c["topic"]: c["schemaName"] for c in client.channels.values()}
    assert advertised[TOPIC_IMAGE] == "foxglove.CompressedImage"
    assert advertised[TOPIC_KEYPOINTS] == "foxglove.ImageAnnotations"
    got = {topic: [(t, m) for name, t, m in client.got if name == topic] for topic in advertised}
    assert all(len(messages) == FRAMES for messages in got.values())

    recorded = list(SessionReader(session).frames())
    tracker = PoseTracker()  # the same model on the same frames: the keypoints to expect
    posed = 0
    for frame, (t_image, image), (t_points, points) in zip(recorded, got[TOPIC_IMAGE],
                                                            got[TOPIC_KEYPOINTS], strict=True):
        assert t_image == t_points == image.timestamp.seconds * 10**9 + image.timestamp.nanos
        decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        assert image.format == "jpeg" and decoded.shape == frame.rgb.shape
        assert np.abs(decoded.astype(int) - frame.rgb).mean() < 2  # the frame, re-encoded q95
        pose = tracker.track(frame.rgb)
        shapes = [[(p.x, p.y) for p in shape.points] for shape in points.points]
        if pose is None:
            assert shapes == []
            continue
        posed += 1
        arms = arm_keypoints(pose.landmarks)
        assert shapes == [arms["left"], arms["left"], arms["right"], arms["right"]]
        assert all(0 <= x < 640 and 0 <= y < 480 for x, y in arms["left"] + arms["right"])
    assert posed == view.report.posed >= FRAMES // 2

    daemon = replay_to_plugins([], session, fast=True)  # what the daemon publishes for it
    assert len(daemon) == FRAMES
    for k, (payload, (t_angles, angles)) in enumerate(zip(daemon, got[TOPIC_ANGLES_CLEAN],
                                                          strict=True)):
        assert angles["capture_time"] == payload["capture_time"]  # on the 30-fps grid
        # one time axis with the images: apart by the grid's shift from the capture, to the ns
        shift = round(payload["capture_time"] * 1e9) - round(recorded[k].capture_time * 1e9)
        assert t_angles - got[TOPIC_IMAGE][k][0] == shift and abs(shift) < 1e7
        assert {s: angles[s] for s in ("left", "right")} == {s: payload[s] for s in ("left", "right")}
    assert any(p[s]["raw"] is not None for p in daemon for s in ("left", "right"))


def test_a_missing_or_damaged_session_or_a_busy_port_is_one_line(session, tmp_path, capsys):
    def error(*args: str) -> str:
        assert main(["view", *args]) == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        return err

    assert "no session" in error(str(tmp_path / "none.mcap"))
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(b"not a session\n")
    assert "not an MCAP session" in error(str(damaged))
    taken = load_plugin("foxglove", port="0")
    try:
        assert f"cannot serve on 127.0.0.1:{taken.port}" in error(str(session), "--port",
                                                                   str(taken.port))
    finally:
        taken.close()


def test_a_session_damaged_midway_shows_and_cleans_every_frame_before_the_damage(session, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = session.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # a recording killed mid-frame
    view = SessionView(cut, load_model("default"), port=0)
    client = Client(view.port, channels=5, last=TOPIC_IMAGE)
    try:
        assert client.subscribed.wait(10), "the server never advertised its channels"
        with pytest.raises(MocapFormatError, match="cut off mid-frame") as damage:
            serve_view(view, threading.Event(), True, lambda line: None)
    finally:
        client.stop.set()
        client.thread.join(5)
    intact = damage.value.partial
    assert 0 < intact < FRAMES and view.report.frames == view.report.cleaned == intact
    assert sum(name == TOPIC_IMAGE for name, _, _ in client.got) == intact
    assert sum(name == TOPIC_ANGLES_CLEAN for name, _, _ in client.got) == intact
