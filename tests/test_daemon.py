"""The daemon end to end with real ZeroMQ sockets on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT, TOPIC_RAW, TOPIC_STATUS
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.replay.capture import read_capture
from mocapfilter.replay.source import SAMPLE_SESSION
from tests.daemonkit import Collector, Running, config_for, request


def ended(c: Collector) -> bool:
    return any(p["event"] == "source.ended" for p in c.of(TOPIC_EVENT))


def test_replay_reaches_a_subscriber_complete_in_order_and_equal_to_batch_cleaning(model, context):
    config = config_for(daemon={"wait_for_subscribers": 1})
    with Running(config, model) as daemon:
        sub = Collector(context, daemon.pub_endpoint)  # the replay starts when it is in
        assert sub.wait_for(ended)
        assert sub.wait_for(lambda c: any(p["frames_out"] == 600 for p in c.of(TOPIC_STATUS)))
        sub.close()
    frames = list(read_capture(SAMPLE_SESSION))
    clean = sub.of(TOPIC_CLEAN)
    assert [p["seq"] for p in clean] == list(range(len(frames)))
    assert len(sub.of(TOPIC_RAW)) == len(frames)
    raw = np.array([[f.left, f.right] for f in frames])
    got = np.array([[p["left"]["angle"], p["right"]["angle"]] for p in clean])
    np.testing.assert_allclose(got, model.clean(raw), atol=KERNEL_TOLERANCE, rtol=0)
    filled = np.array([[p["left"]["filled"], p["right"]["filled"]] for p in clean])
    np.testing.assert_array_equal(filled, np.isnan(raw))
    for p in clean:
        assert p["publish_time"] >= p["capture_time"] and p["latency"] >= 0
        assert p["schema"] == 1


def test_a_subscriber_that_never_reads_does_not_stall_the_daemon(model, context, tmp_path):
    from mocapfilter.skeleton.anglestream import AngleStream, write_angle_csv

    n = 20000
    write_angle_csv(AngleStream.from_angles(30 + 10 * np.sin(np.arange(n) / 9), np.full(n, 40.0),
                                            30.0), tmp_path / "long.csv")
    config = config_for(tmp_path / "long.csv", network={"sndhwm": 10})
    stuck = context.socket(zmq.SUB)
    stuck.setsockopt(zmq.RCVHWM, 10)
    stuck.setsockopt_string(zmq.SUBSCRIBE, "")
    with Running(config, model) as daemon:
        stuck.connect(daemon.pub_endpoint)
        start = time.monotonic()
        while daemon.stats.frames_out < n and time.monotonic() - start < 60:
            time.sleep(0.05)
        assert daemon.stats.frames_out == n  # the stuck reader held nothing up
        assert request(context, daemon.control_endpoint, {"cmd": "status"})["frames_out"] == n
    stuck.close(0)


def test_control_socket_answers_and_malformed_requests_get_errors(model, context):
    config = config_for()
    with Running(config, model) as daemon:
        ep = daemon.control_endpoint
        info = request(context, ep, {"cmd": "info"})
        assert info["ok"] and info["schema"] == 1 and info["latency_frames"] == 20
        assert info["lookahead"] == 16 and info["stride"] == 4 and info["fps"] == 30.0
        assert info["endpoints"]["pub"] == daemon.pub_endpoint
        for bad in (b"\xff\xfe", b"not json", b"[1,2]", json.dumps({"cmd": 5}).encode(),
                    json.dumps({"cmd": "explode"}).encode(), json.dumps({"cmd": "record_stop"}).encode(),
                    json.dumps({"cmd": "record_start"}).encode()):
            reply = request(context, ep, bad)
            assert reply["ok"] is False and reply["error"]
        assert request(context, ep, {"cmd": "status"})["ok"]  # still serving
        assert "status" in request(context, ep, {"cmd": "help"})["commands"]


def test_daemon_survives_its_source_ending_and_keeps_serving(model, context):
    config = config_for()
    with Running(config, model) as daemon:
        deadline = time.monotonic() + 20
        while daemon.state != "ended" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert daemon.state == "ended"
        time.sleep(0.2)
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        assert status["source"]["state"] == "ended" and status["frames_out"] == 600


def test_malformed_recording_is_an_event_naming_the_line_and_the_daemon_keeps_serving(
        model, context, tmp_path):
    good = SAMPLE_SESSION.read_text().splitlines()[:50]
    bad = tmp_path / "broken.jsonl"
    bad.write_text("\n".join(good + ['{"schema": 1, "seq": "x"}']) + "\n")
    config = config_for(bad, daemon={"wait_for_subscribers": 1})
    with Running(config, model) as daemon:
        sub = Collector(context, daemon.pub_endpoint)
        assert sub.wait_for(lambda c: any(p["event"] == "source.failed" for p in c.of(TOPIC_EVENT)))
        failed = [p for p in sub.of(TOPIC_EVENT) if p["event"] == "source.failed"][0]
        assert "broken.jsonl:51" in failed["detail"]
        assert sub.wait_for(lambda c: len(c.of(TOPIC_CLEAN)) == 50)  # nothing before it lost
        assert request(context, daemon.control_endpoint, {"cmd": "status"})["ok"]
        sub.close()


def test_recording_the_raw_stream_through_the_control_socket(model, context, tmp_path):
    config = config_for(fast=False, daemon={"recordings_dir": str(tmp_path)})
    with Running(config, model) as daemon:
        path = tmp_path / "rec.jsonl"
        assert request(context, daemon.control_endpoint,
                       {"cmd": "record_start", "path": "rec.jsonl"})["path"] == str(path)
        time.sleep(0.5)
        reply = request(context, daemon.control_endpoint, {"cmd": "record_stop"})
        assert reply["ok"] and reply["frames"] > 5
    frames = list(read_capture(path))
    assert len(frames) == reply["frames"]
    seqs = [f.seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_sigterm_mid_stream_loses_no_received_frame(context, tmp_path):
    from tests.modelkit import shipped_copies as make

    make(tmp_path / "models")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[filter]\nmodel = "{tmp_path / "models" / "default"}"\n'
                   '[network]\npub = "tcp://127.0.0.1:5591"\ncontrol = "tcp://127.0.0.1:5592"\n')
    sub = Collector(context, "tcp://127.0.0.1:5591")
    proc = subprocess.Popen([sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg), "replay"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=os.environ | {"PYTHONUNBUFFERED": "1"})
    try:
        assert sub.wait_for(lambda c: len(c.of(TOPIC_RAW)) > 40, timeout=30)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, proc.stderr.read().decode()
    sub.wait_for(lambda c: False, timeout=0.5)
    sub.close()
    raw = [p["seq"] for p in sub.of(TOPIC_RAW)]
    clean = [p["seq"] for p in sub.of(TOPIC_CLEAN)]
    assert raw and clean == list(range(clean[0], clean[0] + len(clean)))
    assert clean[-1] >= raw[-1]  # every received frame was cleaned and published
    assert len(clean) < 600  # it really stopped mid-stream


def test_bad_config_is_a_clear_error(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[network]\nsndhwm = 0\n")
    proc = subprocess.run([sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg), "run"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "[network].sndhwm" in proc.stderr and "bad.toml" in proc.stderr


def test_curve_daemon_serves_authorised_clients_and_nobody_else(model, context, tmp_path):
    from mocapfilter.daemon.client import Subscriber, load_curve_keys
    from mocapfilter.daemon.security import create_keys

    server_pub, server_secret = create_keys(tmp_path / "keys", "server")
    _, client_secret = create_keys(tmp_path / "authorized", "client")
    _, stranger_secret = create_keys(tmp_path / "strangers", "stranger")
    config = config_for(fast=False, network={"curve": True, "server_secret_key": str(server_secret),
                                             "authorized_keys": str(tmp_path / "authorized")})
    with Running(config, model) as daemon:
        good = Subscriber(daemon.pub_endpoint, ("angles.",), context=context,
                          curve=load_curve_keys(server_pub, client_secret))
        bad = Subscriber(daemon.pub_endpoint, ("angles.",), context=context,
                         curve=load_curve_keys(server_pub, stranger_secret))
        plain = Subscriber(daemon.pub_endpoint, ("angles.",), context=context)
        assert good.recv(5.0) is not None
        time.sleep(1.0)
        assert bad.recv(0.5) is None and plain.recv(0.5) is None
        for s in (good, bad, plain):
            s.close()


def test_camera_source_without_a_device_is_an_event_and_the_daemon_keeps_serving(model, context):
    import depthai as dai

    if dai.Device.getAllAvailableDevices():
        pytest.skip("a camera is connected: the no-device path cannot be shown")
    config = config_for(source={"kind": "camera"}, camera={"device_timeout_ms": 300})
    with Running(config, model) as daemon:
        deadline = time.monotonic() + 15
        while daemon.state != "failed" and time.monotonic() < deadline:
            time.sleep(0.05)
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        assert status["ok"] and status["source"]["state"] == "failed"


class _FlakySource:
    """A source that loses its device mid-take and gets it back (what CameraSource yields)."""

    name, source_fps, fast = "flaky", 30.0, True

    def frames(self, stop):
        from mocapfilter.daemon.protocol import RawFrame, SourceEvent

        for i in range(40):
            yield RawFrame(i, i / 30, 40.0, 50.0)
        yield SourceEvent("source.lost", "flaky: unplugged")
        yield SourceEvent("source.reconnected", "flaky")
        for i in range(60, 100):  # the frames the device missed become missing samples
            yield RawFrame(i, i / 30, 40.0, 50.0)


def test_source_events_are_published_in_line_with_the_frames(model, context):
    with Running(config_for(daemon={"paused": True}), model, _FlakySource) as daemon:
        sub = Collector(context, daemon.pub_endpoint)
        time.sleep(0.3)
        assert request(context, daemon.control_endpoint, {"cmd": "start"})["started"]
        assert sub.wait_for(ended)
        sub.close()
    events = [p["event"] for p in sub.of(TOPIC_EVENT)]
    assert events == ["source.connected", "source.lost", "source.reconnected", "source.ended"]
    lost = next(p for p in sub.of(TOPIC_EVENT) if p["event"] == "source.lost")
    assert lost["seq"] == 39 and lost["detail"] == "flaky: unplugged"
    clean = sub.of(TOPIC_CLEAN)
    assert [p["seq"] for p in clean] == list(range(100))
    assert all(p["left"]["filled"] for p in clean[40:60])
    assert not any(p["left"]["filled"] for p in clean[:40] + clean[60:])


def test_the_hot_path_messages_are_the_documented_payloads_byte_for_byte():
    """raw_message / clean_messages (the daemon's encoders) give exactly the bytes of
    encode(topic, raw_payload / clean_payload), NaN, infinities and numpy scalars included (a
    cleaned frame's capture time is a grid time: always a float)."""
    import math

    from mocapfilter.daemon.protocol import (
        CleanFrame,
        RawFrame,
        clean_messages,
        clean_payload,
        encode,
        raw_message,
        raw_payload,
    )

    values = [12.5, math.nan, math.inf, -math.inf, -0.0, 0.1 + 0.2, np.float64(31.0), 7,
              np.float32(0.9), np.float64(np.nan), 1e-05, -2.5e-7, 3e16, 5e-324]
    rng = np.random.default_rng(0)
    for _ in range(400):
        left, right, lc, rc, raw_left, raw_right = (values[i] for i in
                                                    rng.integers(0, len(values), 6))
        capture_time = [float(rng.uniform(0, 1e4)), 1e-06, 2e17, 7][int(rng.integers(0, 4))]
        frame = RawFrame(int(rng.integers(0, 10**6)), capture_time, left, right, lc, rc)
        t = float(rng.uniform(1.7e9, 1.8e9))
        session, k = "0123abcd4567", int(rng.integers(0, 10**9))
        assert raw_message(frame, t, session, k) == encode(TOPIC_RAW, raw_payload(frame, t),
                                                           session, k)[1]
        clean = CleanFrame(frame.seq, float(frame.capture_time), left, right, raw_left,
                           raw_right, math.isnan(raw_left), math.isnan(raw_right), t - 0.6)
        [body] = clean_messages(clean.seq, [[left, right]], [(clean.capture_time, raw_left,
                                raw_right, clean.received_time, clean.filled_left,
                                clean.filled_right)], t, session, k)
        assert body == encode(TOPIC_CLEAN, clean_payload(clean, t), session, k)[1]


def test_raw_frame_is_still_a_frozen_dataclass():
    """RawFrame's hand-written __init__ (speed) keeps the dataclass' fields, defaults and rules."""
    import dataclasses

    from mocapfilter.daemon.protocol import RawFrame

    frame = RawFrame(3, 0.1, 10.0, np.nan)
    assert [f.name for f in dataclasses.fields(RawFrame)] == [
        "seq", "capture_time", "left", "right", "left_confidence", "right_confidence"]
    assert (frame.left_confidence, frame.right_confidence) == (1.0, 1.0)
    assert RawFrame(3, 0.1, 10.0, 20.0, 0.5) == RawFrame(seq=3, capture_time=0.1, left=10.0,
                                                           right=20.0, left_confidence=0.5)
    assert hash(RawFrame(1, 0.0, 1.0, 2.0)) == hash(RawFrame(1, 0.0, 1.0, 2.0))
    assert dataclasses.replace(frame, seq=4).seq == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.seq = 5


def test_pipeline_blocks_are_the_clean_frames_fields(model):
    """feed_block / flush_block (what the daemon publishes from) carry exactly feed_many's frames;
    a frame is filled where its sample was missing, or seen and rejected as a spike."""
    import dataclasses

    from mocapfilter.daemon.pipeline import Pipeline
    from mocapfilter.daemon.protocol import RawFrame

    rng = np.random.default_rng(5)
    frames = [RawFrame(s, s / 30, float(rng.uniform(0, 90)) if rng.uniform() > 0.2 else np.nan,
                       40.0 + (50.0 if s % 37 == 5 else rng.normal(0, 0.5)))
              for s in range(300) if rng.uniform() > 0.05]
    a, b = Pipeline(model), Pipeline(model)
    rows, objects = [], []

    def add(block, fed=None):
        first, cleaned, grid = block[:3]
        assert fed is None or block[3] == fed  # no long gaps here: every frame went in
        rows.extend((first + i, g[0], c[0], c[1], g[1], g[2], g[4], g[5], g[3])
                    for i, (c, g) in enumerate(zip(cleaned, grid, strict=True)))

    for start, size in ((0, 1), (1, 40), (41, 1), (42, 1), (43, 100), (143, 1)):
        chunk = [(f, 1.0) for f in frames[start:start + size]]
        add(a.feed_block(chunk), len(chunk))
        objects += b.feed_many(chunk)
    for f in frames[144:]:
        add(a.feed_block([(f, 2.0)]), 1)
        objects += b.feed(f, 2.0)
    add(a.flush_block())
    objects += b.flush()
    assert [r[0] for r in rows] == list(range(len(rows)))
    assert len(rows) == frames[-1].seq - frames[0].seq + 1
    for row, frame in zip(rows, objects, strict=True):
        got, want = np.array(row, dtype=float), np.array(dataclasses.astuple(frame), dtype=float)
        np.testing.assert_array_equal(got, want)
    from mocapfilter.models.noise import measured_levels

    raw = np.array([(f.raw_left, f.raw_right) for f in objects])
    filled = np.array([(f.filled_left, f.filled_right) for f in objects])
    stream, _ = measured_levels(raw, True)  # the batch despiking of the grid's samples
    np.testing.assert_array_equal(filled, np.isnan(stream))
    spikes = np.array([f.seq % 37 == 5 and not np.isnan(f.raw_right) for f in objects])
    assert filled[spikes, 1].all() and spikes.sum() >= 5  # seen, rejected, marked


class _SlowSource:
    """A live-like source: a frame every 0.15 s (longer than the loop's longest sleep), noting
    when each one left it."""

    name, source_fps, fast = "slow", 30.0, False

    def __init__(self) -> None:
        self.sent: dict[int, float] = {}

    def frames(self, stop):
        from mocapfilter.daemon.protocol import RawFrame

        for i in range(12):
            if stop.wait(0.15):
                return
            self.sent[i] = time.time()
            yield RawFrame(i, i / 30, 40.0, 50.0)


def test_an_idle_loop_still_publishes_each_frame_at_once_and_answers_requests(model, context):
    """Between frames the loop waits up to IDLE_WAIT_S for the next one: a frame wakes it at
    once, a control request is answered within that wait."""
    from mocapfilter.daemon.service import IDLE_WAIT_S

    source = _SlowSource()
    with Running(config_for(), model, lambda: source) as daemon:
        sub = Collector(context, daemon.pub_endpoint, topics=(TOPIC_RAW,))
        waits = []
        for _ in range(5):
            start = time.monotonic()
            assert request(context, daemon.control_endpoint, {"cmd": "status"})["ok"]
            waits.append(time.monotonic() - start)
            time.sleep(0.07)
        assert sub.wait_for(lambda c: len(c.of(TOPIC_RAW)) == 12, timeout=10)
        sub.close()
    delays = [p["publish_time"] - source.sent[p["seq"]] for p in sub.of(TOPIC_RAW)]
    assert np.median(delays) < 0.03, delays  # not a poll timer
    assert np.median(waits) < IDLE_WAIT_S + 0.03, waits
