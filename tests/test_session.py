"""Recorded RGB-D sessions on real Bonn frames: the MCAP format (round trip, truncation, a killed
writer), the TUM/Bonn importer, and replay through the camera's own path (host depthai Sync, pose,
lifting), including a device that goes away and comes back, and the recorder."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from mocapfilter.daemon.cli import main
from mocapfilter.daemon.protocol import RawFrame, SourceEvent
from mocapfilter.models.noise import SPIKE_FLOOR
from mocapfilter.replay.graph import CameraError, CameraLost, GraphSource
from mocapfilter.replay.recorder import SessionRecorder, record
from mocapfilter.replay.rgbd_import import associations, import_rgbd
from mocapfilter.replay.session import SessionInfo, SessionReader, SessionWriter
from mocapfilter.replay.session_source import SessionGraph, session_source
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.lift import Intrinsics
from tests.conftest import SHARED, need

BONN = SHARED / "data" / "rgbd" / "bonn_crowd"
INTRINSICS = Intrinsics(fx=542.822841, fy=542.576870, cx=315.593520, cy=237.756098)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bonn() -> Path:
    return need(BONN)


@pytest.fixture(scope="module")
def pairs(bonn):
    return associations(bonn)


@pytest.fixture(scope="module")
def bonn_session(bonn, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("s") / "bonn.mcap"
    assert import_rgbd(bonn, path, INTRINSICS) == 150
    return path


@pytest.fixture(scope="module")
def lossless_session(bonn, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("s") / "bonn_png.mcap"
    assert import_rgbd(bonn, path, INTRINSICS, lossless_colour=True) == 150
    return path


def small_session(pairs, path: Path, n: int, blank_depth=range(0)) -> Path:
    """The first ``n`` Bonn frames as a live recording would write them (JPEG colour, angles)."""
    info = SessionInfo(640, 480, 30.0, 1 / 5000, INTRINSICS, "test")
    with SessionWriter(path, info) as w:
        for i, p in enumerate(pairs[:n]):
            depth = cv2.imread(str(p.depth), cv2.IMREAD_UNCHANGED)
            if i in blank_depth:
                depth = np.zeros_like(depth)
            w.write(i, p.time, cv2.imread(str(p.rgb)), depth, RawFrame(i, p.time, 10.0 + i, math.nan,
                                                                         0.9, 0.0))
    return path


# ---------------------------------------------------------------- the format


def test_import_keeps_depth_and_times_exactly_and_colour_close(bonn_session, pairs) -> None:
    frames = list(SessionReader(bonn_session).frames())
    assert [f.seq for f in frames] == list(range(150))
    for frame, pair in zip(frames[::37], pairs[::37], strict=True):
        assert frame.capture_time == pytest.approx(pair.time, abs=1e-6)
        assert np.array_equal(frame.depth, cv2.imread(str(pair.depth), cv2.IMREAD_UNCHANGED))
        colour = cv2.imread(str(pair.rgb)).astype(int)
        assert np.abs(frame.rgb.astype(int) - colour).mean() < 3.0  # JPEG q95


def test_lossless_import_keeps_colour_bytes_depth_and_times_exactly(lossless_session, pairs) -> None:
    reader = SessionReader(lossless_session)
    info = reader.info
    assert (info.width, info.height, info.intrinsics) == (640, 480, INTRINSICS)
    assert info.depth_scale_m == pytest.approx(1 / 5000) and info.fps == pytest.approx(29.8, abs=0.3)
    frames = list(reader.frames())
    assert [f.seq for f in frames] == list(range(150))
    for frame, pair in zip(frames[::37], pairs[::37], strict=True):
        assert frame.capture_time == pytest.approx(pair.time, abs=1e-6)
        assert np.array_equal(frame.rgb, cv2.imread(str(pair.rgb)))  # PNG kept: lossless
        assert np.array_equal(frame.depth, cv2.imread(str(pair.depth), cv2.IMREAD_UNCHANGED))
        assert frame.angles is None  # an imported session has no live angles


def test_live_recording_round_trip_keeps_depth_and_angles(pairs, tmp_path) -> None:
    frames = list(SessionReader(small_session(pairs, tmp_path / "s.mcap", 4)).frames())
    depth = cv2.imread(str(pairs[2].depth), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(frames[2].depth, depth) and frames[2].depth.dtype == np.uint16
    colour = cv2.imread(str(pairs[2].rgb)).astype(int)
    assert np.abs(frames[2].rgb.astype(int) - colour).mean() < 3.0  # JPEG q95
    a = frames[2].angles
    assert (a.seq, a.left, a.left_confidence, a.right_confidence) == (2, 12.0, 0.9, 0.0)
    assert math.isnan(a.right) and a.capture_time == pairs[2].time


def test_a_truncated_session_reads_up_to_the_damage_and_says_where(pairs, tmp_path) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 6)
    data = path.read_bytes()
    whole = list(SessionReader(path).frames())
    for cut in (0.35, 0.6, 0.9):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[: int(len(data) * cut)])
        got = []
        with pytest.raises(MocapFormatError, match=r"cut\d\.\d+\.mcap: cut off mid-frame .*after frame "
                                                   r"\d+; the \d+ frames before it are intact") as err:
            got.extend(SessionReader(cut_path).frames())
        assert err.value.partial == len(got) >= 1
        for a, b in zip(got, whole, strict=False):
            assert a.seq == b.seq and np.array_equal(a.depth, b.depth)


def test_not_a_session_is_a_clear_error(tmp_path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(MocapFormatError, match="junk.mcap: not an MCAP session"):
        SessionReader(junk)
    other = tmp_path / "other.mcap"  # an MCAP file, but not a session (no metadata, no calibration)
    with open(other, "wb") as f:
        from mcap.writer import Writer

        w = Writer(f)
        w.start()
        ch = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(ch, 0, b"{}", 0)
        w.finish()
    with pytest.raises(MocapFormatError, match=r"other.mcap: not a mocapfilter session \(no "
                                               r"mocapfilter.session metadata"):
        SessionReader(other)
    with pytest.raises(FileNotFoundError, match="no session"):
        SessionReader(tmp_path / "absent.mcap")


KILLED_WRITER = """
import sys, numpy as np
from mocapfilter.replay.session import SessionInfo, SessionWriter
from mocapfilter.skeleton.lift import Intrinsics
w = SessionWriter(sys.argv[1], SessionInfo(64, 48, 30.0, 0.001, Intrinsics(50, 50, 32, 24)))
rng = np.random.default_rng(0)
for i in range(100000):
    w.write(i, i / 30, rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
            rng.integers(0, 5000, (48, 64)).astype(np.uint16))
    print(i, flush=True)
"""


def test_a_killed_recorder_loses_at_most_the_frame_in_flight(tmp_path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    written = -1
    for line in proc.stdout:
        written = int(line)
        if written >= 40:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    proc.stdout.close()
    got = []
    with pytest.raises(MocapFormatError):
        got.extend(SessionReader(path).frames())
    # every frame it said was written is there (it may have written one more before the kill)
    assert len(got) >= written + 1
    assert [f.seq for f in got] == list(range(len(got)))


# ---------------------------------------------------------------- the importer


def test_import_error_names_the_list_line_and_keeps_the_frames_before(bonn, tmp_path) -> None:
    folder = tmp_path / "bonn"
    folder.mkdir()
    for sub in ("rgb", "depth"):
        (folder / sub).symlink_to(bonn / sub)
    lines = (bonn / "associations.txt").read_text().splitlines()
    lines[4] = lines[4].replace("rgb/", "rgb/missing_")  # line 5 (a comment is line 1)
    (folder / "associations.txt").write_text("\n".join(lines[:8]) + "\n")
    out = tmp_path / "partial.mcap"
    with pytest.raises(MocapFormatError, match=r"associations.txt:5: cannot read .*missing_"):
        import_rgbd(folder, out, INTRINSICS)
    assert [f.seq for f in SessionReader(out).frames()] == [0, 1, 2]


def test_import_pairs_rgb_and_depth_lists_by_nearest_time(bonn, tmp_path) -> None:
    folder = tmp_path / "tum"
    folder.mkdir()
    for sub in ("rgb", "depth"):
        (folder / sub).symlink_to(bonn / sub)
    rows = [line.split() for line in (bonn / "associations.txt").read_text().splitlines()
            if not line.startswith("#")][:5]
    (folder / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{r[0]} {r[1]}\n" for r in rows))
    (folder / "depth.txt").write_text("".join(f"{r[2]} {r[3]}\n" for r in reversed(rows)))
    got = associations(folder)
    assert [(p.rgb.name, p.depth.name) for p in got] == [(Path(r[1]).name, Path(r[3]).name) for r in rows]


def test_import_rgbd_command(bonn, tmp_path, capsys) -> None:
    out = tmp_path / "cli.mcap"
    args = ["import-rgbd", str(bonn), "-o", str(out), "--intrinsics", "542.822841", "542.576870",
            "315.593520", "237.756098"]
    assert main(args) == 0
    assert "150 frames" in capsys.readouterr().err
    assert SessionReader(out).info.intrinsics == INTRINSICS
    assert main(["import-rgbd", str(tmp_path), "-o", str(out), "--intrinsics", "1", "1", "1", "1"]) == 1
    assert "no associations.txt" in capsys.readouterr().err


# ---------------------------------------------------------------- replay through the camera path


def test_session_replays_through_host_sync_pose_and_lifting(pairs, tmp_path) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 12, blank_depth=range(6, 9))
    frames = list(session_source(path, fast=True).frames(threading.Event()))
    assert [f.seq for f in frames] == list(range(12))
    assert [f.capture_time for f in frames] == pytest.approx([p.time for p in pairs[:12]], abs=1e-6)
    for f in frames:
        for angle, conf in ((f.left, f.left_confidence), (f.right, f.right_confidence)):
            assert (math.isnan(angle) and conf == 0.0) or (0.0 <= angle <= 160.0 and conf > 0)
    assert any(math.isfinite(f.left) or math.isfinite(f.right) for f in frames[:6])
    for f in frames[6:9]:  # no depth: missing samples, never a zero or a guess
        assert math.isnan(f.left) and math.isnan(f.right)


def test_paced_session_replay_keeps_the_recorded_rate(pairs, tmp_path) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 8)
    source = session_source(path, fast=False)
    start = time.monotonic()
    arrivals = [time.monotonic() for _ in source.frames(threading.Event())]
    # frame 7 is not sent before its recorded time after frame 0 (pose may add to that, never less)
    assert len(arrivals) == 8 and arrivals[-1] - start >= pairs[7].time - pairs[0].time


def test_damaged_session_replays_up_to_the_damage_then_raises(pairs, tmp_path) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 6)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.7)])
    got = []
    with pytest.raises(MocapFormatError, match=r"s.mcap: cut off mid-frame"):
        got.extend(session_source(path, fast=True).frames(threading.Event()))
    assert [f.seq for f in got] == list(range(len(got))) and len(got) >= 3


class UnpluggedAfter(SessionGraph):
    """A session graph whose depthai pipeline is stopped after ``n`` groups, as when the cable is
    pulled: the next call finds it stopped and reports the loss as the device graph does."""

    def __init__(self, path, n: int) -> None:
        super().__init__(path, fast=True)
        self.n = n

    def next_group(self, timeout: timedelta):
        if self.n == 0:
            self.pipeline.stop()
            self.n = -1
        if not self.pipeline.isRunning():
            raise CameraLost("the camera pipeline stopped (device disconnected?)")
        self.n -= 1
        return super().next_group(timeout)


def test_a_lost_camera_is_an_event_reopened_with_backoff_and_the_gap_is_missing_frames(pairs, tmp_path):
    path = small_session(pairs, tmp_path / "s.mcap", 6)
    opened = []

    def open_graph():
        opened.append(time.monotonic())
        if len(opened) == 2:
            raise CameraError("no OAK camera found (still being plugged in)")
        return UnpluggedAfter(path, 4) if len(opened) == 1 else SessionGraph(path, fast=True)

    source = GraphSource(open_graph, "flaky", 30.0, backoff_s=(0.2,))
    items = list(source.frames(threading.Event()))
    kinds = [type(i).__name__ if isinstance(i, SourceEvent) else "frame" for i in items]
    assert kinds == ["frame"] * 4 + ["SourceEvent"] * 2 + ["frame"] * 6
    assert [items[4].name, items[5].name] == ["source.lost", "source.reconnected"]
    assert "device disconnected" in items[4].detail
    assert len(opened) == 3 and opened[2] - opened[1] >= 0.2  # backed off between attempts
    after = [f.seq for f in items[6:]]
    assert after == list(range(after[0], after[0] + 6))
    # away for two backoff waits (>= 0.4 s = 12 periods at 30 fps): a gap of missing samples for
    # the cleaner, not closed up
    assert after[0] - 3 >= 12
    assert items[6].capture_time - items[3].capture_time == pytest.approx((after[0] - 3) / 30)


def test_recorder_writes_every_frame_the_source_delivers(pairs, tmp_path) -> None:
    source_path = small_session(pairs, tmp_path / "src.mcap", 10)
    recorder = SessionRecorder(tmp_path / "rec.mcap", 30.0)
    source = GraphSource(lambda: SessionGraph(source_path, fast=True), "virtual", 30.0, tap=recorder)
    record(source, recorder, threading.Event(), seconds=None)
    recorder.close()
    got = list(SessionReader(tmp_path / "rec.mcap").frames())
    # pose is deterministic: the same source again gives the angles that were recorded
    again = list(GraphSource(lambda: SessionGraph(source_path, fast=True), "virtual", 30.0)
                 .frames(threading.Event()))
    assert len(got) == len(again) == 10
    for f, g in zip(got, again, strict=True):
        assert (f.angles.seq, f.angles.capture_time) == (g.seq, g.capture_time)
        np.testing.assert_array_equal([f.angles.left, f.angles.right, f.angles.left_confidence],
                                      [g.left, g.right, g.left_confidence])
    originals = list(SessionReader(source_path).frames())
    assert all(np.array_equal(a.depth, b.depth) for a, b in zip(got, originals, strict=True))
    assert SessionReader(tmp_path / "rec.mcap").info.intrinsics == INTRINSICS


def test_a_recorder_on_a_full_disk_stops_itself_and_the_source_goes_on(pairs, tmp_path) -> None:
    source_path = small_session(pairs, tmp_path / "src.mcap", 6)
    recorder = SessionRecorder(tmp_path / "full.mcap", 30.0, file=open("/dev/full", "wb"))  # noqa: SIM115
    source = GraphSource(lambda: SessionGraph(source_path, fast=True), "virtual", 30.0, tap=recorder)
    frames = list(source.frames(threading.Event()))
    assert len(frames) == 6  # every frame still came
    assert recorder.error is not None and "No space left on device" in recorder.error
    assert "full.mcap" in recorder.error
    recorder.close()  # and closing again is quiet


def test_record_without_a_camera_says_so(capsys, tmp_path) -> None:
    import depthai as dai

    if dai.Device.getAllAvailableDevices():
        pytest.skip("a camera is connected")
    out = tmp_path / "none.mcap"
    assert main(["record", "-o", str(out), "--seconds", "1"]) == 1
    assert "no OAK camera found" in capsys.readouterr().err
    assert not out.exists()


# ---------------------------------------------------------------- through the daemon to a subscriber


def run_daemon_on(session: Path, context):
    from mocapfilter.daemon.protocol import TOPIC_EVENT
    from mocapfilter.models.inference import load_model
    from tests.daemonkit import Collector, Running, config_for

    config = config_for(session, daemon={"wait_for_subscribers": 1})
    with Running(config, load_model("default"), lambda: session_source(session, fast=True)
                 ) as daemon:
        sub = Collector(context, daemon.pub_endpoint)
        assert sub.wait_for(lambda c: any(p["event"] in ("source.ended", "source.failed")
                                          for p in c.of(TOPIC_EVENT)), timeout=120)
        assert sub.wait_for(lambda c: len(c.of("angles.clean")) == len(c.of("angles.raw")), 10)
        sub.close()
    return sub


@pytest.fixture
def context():
    import zmq

    ctx = zmq.Context()
    yield ctx
    ctx.destroy(linger=0)


def test_the_bonn_session_reaches_a_zeromq_subscriber_whole(bonn_session, context) -> None:
    sub = run_daemon_on(bonn_session, context)
    raw, clean = sub.of("angles.raw"), sub.of("angles.clean")
    assert [p["seq"] for p in clean] == list(range(150)) and len(raw) == 150
    assert [p["event"] for p in sub.of("event")] == ["source.connected", "source.ended"]
    measured = [p[side]["angle"] for p in raw for side in ("left", "right")
                if p[side]["angle"] is not None]
    assert len(measured) > 100  # people are found on most frames
    assert all(0.0 <= a <= 160.0 for a in measured)
    rejected = 0
    for p in clean:  # every frame comes out cleaned, the missing ones filled
        for side in ("left", "right"):
            assert p[side]["angle"] is not None
            assert p[side]["filled"] or p[side]["raw"] is not None
            if p[side]["filled"] and p[side]["raw"] is not None:  # seen, rejected as a spike:
                rejected += 1  # the pose path's glitch, far off the cleaned curve
                assert abs(p[side]["angle"] - p[side]["raw"]) > SPIKE_FLOOR / 2
    assert rejected < 0.05 * len(measured)


def test_a_damaged_session_through_the_daemon_is_an_event_after_its_good_frames(pairs, tmp_path,
                                                                                context) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 8)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.8)])
    sub = run_daemon_on(path, context)
    failed = [p for p in sub.of("event") if p["event"] == "source.failed"]
    assert len(failed) == 1 and "s.mcap: cut off mid-frame" in failed[0]["detail"]
    good = len(sub.of("angles.raw"))
    assert good >= 5 and f"the {good} frames before it are intact" in failed[0]["detail"]
    assert [p["seq"] for p in sub.of("angles.clean")] == list(range(good))


def test_replay_command_runs_a_session_to_its_end(pairs, tmp_path, caplog) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 5)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[network]\npub = "tcp://127.0.0.1:*"\ncontrol = "tcp://127.0.0.1:*"\n')
    caplog.set_level("INFO", logger="mocapfilter.daemon.service")
    assert main(["--config", str(cfg), "replay", str(path), "--fast"]) == 0
    assert "event source.ended session:s.mcap" in caplog.text


def test_the_daemon_records_a_session_through_its_control_socket(pairs, tmp_path, context) -> None:
    from mocapfilter.models.inference import load_model
    from tests.daemonkit import Collector, Running, config_for, request

    source_path = small_session(pairs, tmp_path / "src.mcap", 10)
    out = tmp_path / "take.mcap"
    config = config_for(source_path, daemon={"paused": True, "recordings_dir": str(tmp_path)})
    with Running(config, load_model("default"), lambda: session_source(source_path, fast=True)
                 ) as daemon:
        deadline = time.monotonic() + 10
        while daemon.source is None and time.monotonic() < deadline:
            time.sleep(0.02)
        sub = Collector(context, daemon.pub_endpoint, topics=("event",))
        time.sleep(0.3)
        reply = request(context, daemon.control_endpoint, {"cmd": "record_start", "path": "take.mcap"})
        assert reply["ok"] and reply["path"] == str(out), reply
        daemon.start()
        assert sub.wait_for(lambda c: any(p["event"] == "source.ended" for p in c.of("event")), 60)
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        assert status["recording"] == str(out)
        reply = request(context, daemon.control_endpoint, {"cmd": "record_stop"})
        assert reply["ok"] and reply["frames"] == 10, reply
        # the reply can come before the subscriber has read the event it publishes (a busy
        # machine: CI beside another job lost it once): wait for it, then close
        assert sub.wait_for(lambda c: any(p["event"] == "recording.stopped" for p in c.of("event")), 10)
        sub.close()
    events = [p["event"] for p in sub.of("event")]
    assert events[0] == "recording.started" and events[-1] == "recording.stopped"
    got = list(SessionReader(out).frames())
    assert [f.seq for f in got] == list(range(10)) and all(f.angles is not None for f in got)
    originals = list(SessionReader(source_path).frames())
    assert all(np.array_equal(a.depth, b.depth) for a, b in zip(got, originals, strict=True))


def test_an_angle_only_source_cannot_record_a_session(tmp_path, context) -> None:
    from mocapfilter.models.inference import load_model
    from tests.daemonkit import Running, config_for, request

    config = config_for(fast=False, daemon={"recordings_dir": str(tmp_path)})
    config["source"]["loop"] = True
    with Running(config, load_model("default")) as daemon:
        deadline = time.monotonic() + 10
        while daemon.source is None and time.monotonic() < deadline:
            time.sleep(0.02)
        reply = request(context, daemon.control_endpoint,
                        {"cmd": "record_start", "path": "x.mcap"})
        assert not reply["ok"] and "delivers no images" in reply["error"]
        assert not (tmp_path / "x.mcap").exists()
        reply = request(context, daemon.control_endpoint,
                        {"cmd": "record_start", "path": "x.jsonl"})
        assert reply["ok"]


def test_pose_ahead_in_its_thread_gives_exactly_the_sequential_frames(pairs, tmp_path) -> None:
    path = small_session(pairs, tmp_path / "s.mcap", 10, blank_depth=range(3, 5))
    runs = []
    for pipelined in (False, True):
        source = GraphSource(lambda: SessionGraph(path, fast=True), "s", 30.0, pipelined=pipelined)
        runs.append([(f.seq, f.capture_time, f.left, f.right, f.left_confidence, f.right_confidence)
                     for f in source.frames(threading.Event())])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_run_ahead_hands_over_the_items_then_the_error() -> None:
    from mocapfilter.replay.graph import RunAhead

    def items():
        yield from range(5)
        raise MocapFormatError("take.mcap", None, "cut off")

    ahead = RunAhead(items(), depth=2)
    got = []
    with pytest.raises(MocapFormatError, match="take.mcap: cut off"):
        got.extend(ahead)
    assert got == [0, 1, 2, 3, 4]
    with pytest.raises(MocapFormatError):  # it stays at the end
        next(ahead)
    ahead.close()
