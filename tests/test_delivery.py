"""Delivery guarantees with real ZeroMQ sockets and real processes: a replay reaches every
subscriber that keeps up whole, the start gate lets subscribers in first, a stuck subscriber
holds a replay up for stall_s only, live never waits, and every loss is counted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zmq

from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT, TOPIC_RAW, TOPIC_STATUS, RawFrame
from mocapfilter.models.inference import load_model
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.skeleton.anglestream import AngleStream, read_angle_csv, write_angle_csv
from tests.daemonkit import Collector, Running, config_for, free_port, request

ROOT = Path(__file__).resolve().parents[1]


def take(path: Path, n: int, seed: int = 0) -> Path:
    """An n-frame 30-fps angle-stream CSV with 10 % missing samples."""
    t = np.arange(n) / 30.0
    left = 30 + 20 * np.sin(2 * np.pi * t / 1.1)
    left[np.random.default_rng(seed).uniform(size=n) < 0.1] = np.nan
    write_angle_csv(AngleStream.from_angles(left, 60 - left, 30.0), path)
    return path


def ended(c: Collector) -> bool:
    return any(p["event"] in ("source.ended", "source.failed") for p in c.of(TOPIC_EVENT))


def assert_whole(messages: list[tuple[str, dict]]) -> None:
    """One session, and topic_seq contiguous on every topic, from 0 but on the heartbeat (the
    first one may go out before the subscriber is in)."""
    assert len({p["session"] for _, p in messages}) == 1
    for topic in {t for t, _ in messages}:
        counts = [p["topic_seq"] for t, p in messages if t == topic]
        start = counts[0] if topic == TOPIC_STATUS else 0
        assert counts == list(range(start, start + len(counts))), topic


# An independent subscriber: plain pyzmq from docs/protocol.md, nothing of mocapfilter.
PLAIN_SUBSCRIBER = """
import sys, zmq
sub = zmq.Context().socket(zmq.SUB)
sub.setsockopt(zmq.RCVHWM, 0)
for topic in ("angles.", "event"):
    sub.setsockopt_string(zmq.SUBSCRIBE, topic)
sub.connect(sys.argv[1])
with open(sys.argv[2], "wb") as out:
    while sub.poll(30_000):
        topic, payload = sub.recv_multipart()
        out.write(topic + b" " + payload + b"\\n")
        if topic == b"event" and b'"source.ended"' in payload:
            break
"""


def test_fast_replay_reaches_an_independent_subscriber_process_whole_and_equal_to_batch(tmp_path):
    """`mocapfilter replay --fast` with the default config (only the ports moved) and the start
    gate: a plain pyzmq subscriber in its own process gets every raw and cleaned frame, in order,
    the cleaned ones equal to the shipped model's batch cleaning of the same CSV."""
    n = 6000  # a burst six times sndhwm: 55b7061 lost hundreds of frames of such a take
    csv = take(tmp_path / "take.csv", n)
    pub, control = free_port(), free_port()
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[network]\npub = "tcp://127.0.0.1:{pub}"\n'
                   f'control = "tcp://127.0.0.1:{control}"\n')
    out = tmp_path / "got.txt"
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    daemon = subprocess.Popen([sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg),
                               "--log-level", "WARNING", "replay", str(csv), "--fast",
                               "--wait-for-subscribers", "1"], env=env, stderr=subprocess.PIPE)
    subscriber = subprocess.Popen([sys.executable, "-c", PLAIN_SUBSCRIBER,
                                   f"tcp://127.0.0.1:{pub}", str(out)], env=env)
    try:
        assert subscriber.wait(120) == 0
        assert daemon.wait(60) == 0, daemon.stderr.read().decode()
    finally:
        daemon.kill()
        subscriber.kill()
    messages = [(line.split(b" ", 1)[0].decode(), json.loads(line.split(b" ", 1)[1]))
                for line in out.read_bytes().splitlines()]
    assert_whole(messages)
    raw = [p for t, p in messages if t == TOPIC_RAW]
    clean = [p for t, p in messages if t == TOPIC_CLEAN]
    assert [p["seq"] for p in raw] == [p["seq"] for p in clean] == list(range(n))
    assert [p["event"] for t, p in messages if t == TOPIC_EVENT] == ["source.connected",
                                                                      "source.ended"]
    stream = read_angle_csv(csv)
    want = load_model("default").clean(np.column_stack([stream.left, stream.right]))
    got = np.array([[p["left"]["angle"], p["right"]["angle"]] for p in clean])
    np.testing.assert_allclose(got, want, atol=KERNEL_TOLERANCE, rtol=0)


def test_the_gate_waits_for_every_subscriber_then_each_gets_everything(model, context):
    config = config_for(daemon={"wait_for_subscribers": 2})
    with Running(config, model) as daemon:
        first = Collector(context, daemon.pub_endpoint)
        time.sleep(0.4)
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        assert status["source"]["state"] == "waiting" and status["frames_in"] == 0
        second = Collector(context, daemon.pub_endpoint, topics=("angles.clean", "event"))
        assert first.wait_for(ended) and second.wait_for(ended)
        first.close()
        second.close()
    for sub in (first, second):
        assert [p["event"] for p in sub.of(TOPIC_EVENT)][0] == "source.connected"
        assert [p["seq"] for p in sub.of(TOPIC_CLEAN)] == list(range(600))
        assert_whole(sub.messages)
    assert [p["seq"] for p in first.of(TOPIC_RAW)] == list(range(600))


def test_paused_waits_for_a_start_request(model, context):
    with Running(config_for(daemon={"paused": True}), model) as daemon:
        sub = Collector(context, daemon.pub_endpoint)
        time.sleep(0.5)
        assert daemon.stats.frames_in == 0
        assert request(context, daemon.control_endpoint, {"cmd": "start"}) == {"ok": True,
                                                                               "started": True}
        again = request(context, daemon.control_endpoint, {"cmd": "start"})
        assert again["ok"] is False and "already started" in again["error"]
        assert sub.wait_for(ended)
        sub.close()
    assert [p["seq"] for p in sub.of(TOPIC_RAW)] == list(range(600))


def assert_lost_as_counted(got: list[tuple[str, dict]], published: int, dropped: int) -> None:
    """What a stuck subscriber lost (gaps in topic_seq, and the tail it never got) is at least
    send_dropped: what the daemon can see of it (once ZeroMQ has refused a message for a full
    subscriber it skips that subscriber, uncounted, until it has read half its queue)."""
    for topic in {t for t, _ in got}:
        counts = [p["topic_seq"] for t, p in got if t == topic]
        assert counts == sorted(set(counts))
    assert 1 <= dropped <= published - len(got)


def _stuck_socket(context, endpoint: str) -> zmq.Socket:
    stuck = context.socket(zmq.SUB)
    stuck.setsockopt(zmq.RCVHWM, 10)
    stuck.setsockopt(zmq.RCVBUF, 4096)  # the kernel's buffers hold little for it
    stuck.setsockopt_string(zmq.SUBSCRIBE, "")
    stuck.connect(endpoint)
    return stuck


def _read_all(sock: zmq.Socket) -> list[tuple[str, dict]]:
    got = []
    while sock.poll(1000):
        topic, payload = sock.recv_multipart()
        got.append((topic.decode(), json.loads(payload)))
    return got


def test_a_stuck_subscriber_holds_a_replay_up_for_stall_s_then_loses_alone_and_counted(
        model, context, tmp_path):
    n = 6000
    config = config_for(take(tmp_path / "t.csv", n), daemon={"wait_for_subscribers": 2},
                        network={"sndhwm": 50, "stall_s": 0.5, "heartbeat_s": 60.0})
    with Running(config, model) as daemon:
        good = Collector(context, daemon.pub_endpoint)
        stuck = _stuck_socket(context, daemon.pub_endpoint)
        assert good.wait_for(lambda c: any(p["event"] == "subscriber.stalled"
                                           for p in c.of(TOPIC_EVENT)), timeout=30)
        assert good.wait_for(ended, timeout=60)
        stuck_got = _read_all(stuck)  # it wakes up: what it had queued still arrives
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        published, dropped = sum(daemon.topic_seq.values()), daemon.outlet.dropped
        good.close()
    assert [p["seq"] for p in good.of(TOPIC_CLEAN)] == list(range(n))  # it kept up: all of it
    assert [p["seq"] for p in good.of(TOPIC_RAW)] == list(range(n))
    assert_whole(good.messages)
    assert dropped > 0 and status["send_dropped"] == dropped
    assert_lost_as_counted(stuck_got, published, dropped)


class _LiveBurst:
    """A live source (as the camera says it is) that delivers frames faster than anyone reads."""

    name, source_fps, fast, live = "burst", 30.0, True, True

    def __init__(self, n: int) -> None:
        self.n = n

    def frames(self, stop):
        for i in range(self.n):
            yield RawFrame(i, i / 30, 40.0, 50.0)


def test_live_never_waits_for_a_stuck_subscriber_and_counts_what_it_lost(model, context):
    n = 6000
    config = config_for(network={"sndhwm": 20, "heartbeat_s": 60.0},
                        daemon={"wait_for_subscribers": 1})
    with Running(config, model, lambda: _LiveBurst(n)) as daemon:
        stuck = _stuck_socket(context, daemon.pub_endpoint)
        deadline = time.monotonic() + 30
        while daemon.state != "ended" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert daemon.state == "ended" and daemon.stats.frames_out == n
        assert daemon.outlet.stalls == 0  # nothing waited
        stuck_got = _read_all(stuck)
        status = request(context, daemon.control_endpoint, {"cmd": "status"})
        published, dropped = sum(daemon.topic_seq.values()), daemon.outlet.dropped
    assert dropped > 0 and status["send_dropped"] == dropped
    assert_lost_as_counted(stuck_got, published, dropped)


def test_the_readme_example_session_loses_no_frame(tmp_path):
    """README's example, as written (ports moved to free ones): `replay take.bvh
    --wait-for-subscribers 1 &` then `listen --until-end` with the csv and bvh plugins."""
    from mocapfilter.skeleton.bvh import elbows_from_bvh, read_bvh, write_bvh
    from mocapfilter.skeleton.gait import walk_bvh

    write_bvh(walk_bvh(seconds=1.0, fps=30.0, seed=3), tmp_path / "take.bvh")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[network]\npub = "tcp://127.0.0.1:{free_port()}"\n'
                   f'control = "tcp://127.0.0.1:{free_port()}"\n')
    mf = [sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg)]
    replay = subprocess.Popen([*mf, "replay", "take.bvh", "--wait-for-subscribers", "1"],
                              cwd=tmp_path, stderr=subprocess.PIPE)
    try:
        listen = subprocess.run([*mf, "listen", "--until-end", "--plugin", "csv",
                                 "path=take_clean.csv", "--plugin", "bvh", "source=take.bvh",
                                 "path=take_clean.bvh"], cwd=tmp_path, capture_output=True,
                                text=True, timeout=120)
        assert replay.wait(60) == 0, replay.stderr.read().decode()
    finally:
        replay.kill()
    assert listen.returncode == 0, listen.stderr
    source = read_bvh(tmp_path / "take.bvh")
    clean = read_angle_csv(tmp_path / "take_clean.csv")
    np.testing.assert_array_equal(clean.frame, np.arange(len(source)))
    cleaned = elbows_from_bvh(read_bvh(tmp_path / "take_clean.bvh"))
    np.testing.assert_allclose(cleaned["left"], clean.left, atol=1e-3)


def test_the_outlet_knows_which_topics_some_subscriber_takes(context):
    """An XPUB passes each prefix's first subscription and its last cancel: the outlet's view
    follows two subscribers joining and leaving, and a prefix covers the topics under it."""
    from mocapfilter.daemon.outlet import MAX_PREFIXES, Outlet

    pub = context.socket(zmq.XPUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    outlet = Outlet(pub, stall_s=1.0)

    def settle(predicate) -> bool:
        end = time.monotonic() + 5
        while time.monotonic() < end:
            outlet.drain_subscriptions()
            if predicate():
                return True
            time.sleep(0.01)
        return False

    assert not outlet.wanted(b"angles.raw")
    a, b = context.socket(zmq.SUB), context.socket(zmq.SUB)
    a.setsockopt(zmq.SUBSCRIBE, b"angles.clean")
    a.connect(f"tcp://127.0.0.1:{port}")
    assert settle(lambda: outlet.wanted(b"angles.clean"))
    assert not outlet.wanted(b"angles.raw")
    b.setsockopt(zmq.SUBSCRIBE, b"angles.")
    b.setsockopt(zmq.SUBSCRIBE, b"angles.clean")
    b.connect(f"tcp://127.0.0.1:{port}")
    assert settle(lambda: outlet.wanted(b"angles.raw"))
    b.close(0)  # its cancels: angles.clean stays (a has it), angles. goes
    assert settle(lambda: not outlet.wanted(b"angles.raw"))
    assert outlet.wanted(b"angles.clean")
    a.setsockopt(zmq.UNSUBSCRIBE, b"angles.clean")
    assert settle(lambda: not outlet.wanted(b"angles.clean"))
    a.setsockopt(zmq.SUBSCRIBE, b"")  # everything
    assert settle(lambda: outlet.wanted(b"angles.raw") and outlet.wanted(b"event"))
    a.setsockopt(zmq.UNSUBSCRIBE, b"")
    assert settle(lambda: not outlet.wanted(b"angles.raw"))
    for k in range(MAX_PREFIXES + 1):  # a flood of distinct prefixes: everything counts as wanted
        a.setsockopt(zmq.SUBSCRIBE, b"junk%d" % k)
    assert settle(lambda: len(outlet.subscribed) > MAX_PREFIXES)
    assert outlet.wanted(b"angles.raw")
    a.close(0)
    hostile = context.socket(zmq.XSUB)  # raw upstream messages: neither subscribe nor cancel
    hostile.connect(f"tcp://127.0.0.1:{port}")
    for junk in (b"\x07garbage", b"\x00never-subscribed", b"\x02"):
        hostile.send(junk)
    hostile.send(b"\x01angles.clean")
    assert settle(lambda: b"angles.clean" in outlet.subscribed)
    assert b"garbage" not in outlet.subscribed and b"never-subscribed" not in outlet.subscribed
    hostile.close(0)
    pub.close(0)


def test_a_topic_no_subscriber_takes_is_not_built_and_its_numbers_still_count(model, context,
                                                                                tmp_path,
                                                                                monkeypatch):
    """A replay to a subscriber of angles.clean only: every cleaned frame arrives, in order,
    no raw message is made (ZeroMQ would drop them at the socket), and the raw topic's
    topic_seq still counts every frame (a subscriber joining later sees contiguous numbers)."""
    from mocapfilter.daemon import protocol

    made = []
    for name in ("raw_messages", "raw_message"):  # a fast replay's blocks, frames one by one
        real = getattr(protocol, name)
        monkeypatch.setattr(protocol, name, lambda *a, real=real: made.append(1) or real(*a))
    n = 3000
    config = config_for(take(tmp_path / "t.csv", n), daemon={"wait_for_subscribers": 1})
    with Running(config, model) as daemon:
        sub = Collector(context, daemon.pub_endpoint, topics=("angles.clean", "event"))
        assert sub.wait_for(ended, timeout=60)
        raw_seq = daemon.topic_seq[TOPIC_RAW]
        sub.close()
    assert [p["seq"] for p in sub.of(TOPIC_CLEAN)] == list(range(n))
    assert [p["topic_seq"] for p in sub.of(TOPIC_CLEAN)] == list(range(n))
    assert not sub.of(TOPIC_RAW) and not made
    assert raw_seq == n
