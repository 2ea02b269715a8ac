"""Subscriber and plugins: real ZeroMQ sockets on loopback, every built-in plugin's output, the registry."""

from __future__ import annotations

import io
import json
import math
import re
import sys
import threading
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
import zmq
import zmq.auth
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_server import BlockingOSCUDPServer

from mocapfilter.daemon.client import Subscriber, load_curve_keys
from mocapfilter.daemon.plugins import available_plugins, load_plugin, parse_options
from mocapfilter.daemon.plugins.base import PluginError
from mocapfilter.daemon.plugins.clock import CaptureClock, clock_offset
from mocapfilter.daemon.plugins.osc import frame_messages
from mocapfilter.daemon.protocol import (
    TOPIC_CLEAN,
    TOPIC_EVENT,
    TOPIC_RAW,
    TOPIC_STATUS,
    CleanFrame,
    RawFrame,
    clean_from_payload,
    clean_payload,
    decode,
    encode,
    raw_payload,
)
from mocapfilter.models.cleanfile import correction_back
from mocapfilter.replay.capture import read_capture
from mocapfilter.skeleton.amc import AmcMotion, read_amc
from mocapfilter.skeleton.anglestream import read_angle_csv
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.bvh import elbows_from_bvh, find_arm, read_bvh, write_bvh
from mocapfilter.skeleton.convert import amc_to_bvh
from mocapfilter.skeleton.sources import native_stream, to_rate
from tests.daemonkit import replay_to_plugins, short_session

CMU07 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu" / "07"
EXAMPLE = Path(__file__).resolve().parent / "plugin_example"
DOCS = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def clean_msg(seq: int, left: float, right: float, raw_left: float = math.nan,
              raw_right: float = math.nan) -> tuple[str, dict]:
    """An angles.clean message as a subscriber decodes it (through the real encoder)."""
    frame = CleanFrame(seq, seq / 30.0, left, right, raw_left, raw_right, math.isnan(raw_left),
                       math.isnan(raw_right), time.time() - 0.05)
    return decode(encode(TOPIC_CLEAN, clean_payload(frame)))


def raw_msg(seq: int, left: float, right: float) -> tuple[str, dict]:
    return decode(encode(TOPIC_RAW, raw_payload(RawFrame(seq, seq / 30.0, left, right))))


def session(n: int = 40) -> list[tuple[str, dict]]:
    """Cleaned frames 0..n-1 with a raw gap on the left (filled) and a null cleaned right value."""
    out = []
    for k in range(n):
        raw_left = math.nan if 10 <= k < 15 else 20.0 + k
        out.append(clean_msg(k, 20.0 + k + 0.25, 40.0 - k * 0.5, raw_left, 40.0 - k * 0.5 + 0.1))
    return out


def feed(plugin, messages) -> None:
    plugin.start({})
    for topic, payload in messages:
        plugin.handle(topic, payload)


# ------------------------------------------------------------------------------------ subscriber


@pytest.fixture
def pub():
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.PUB)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    yield sock, f"tcp://127.0.0.1:{port}"
    sock.close()


def join(sock: zmq.Socket, sub: Subscriber) -> None:
    """Publish status messages until one arrives: the subscription has reached the publisher."""
    for _ in range(200):
        sock.send_multipart(encode(TOPIC_STATUS, {"state": "probe"}))
        got = sub.recv(0.02)
        if got is not None and got[0] == TOPIC_STATUS:
            while sub.recv(0.05) is not None:  # drain the other probes
                pass
            return
    pytest.fail("the subscriber never received a message on loopback")


def test_subscriber_receives_in_order_and_counts_lost_frames(pub):
    sock, endpoint = pub
    with Subscriber(endpoint, topics=(TOPIC_CLEAN, TOPIC_STATUS)) as sub:
        join(sock, sub)
        before = sub.received
        dropped = {10, 11, 30}
        sent = [k for k in range(50) if k not in dropped]
        for k in sent:
            sock.send_multipart(encode(*raw_msg(k, 1.0, 2.0)))  # not subscribed: never arrives
            sock.send_multipart(encode(*clean_msg(k, k, -k, k, k)))
            if k == 20:
                sock.send_multipart([b"angles.clean", b"not json"])  # skipped and counted
        got = []
        while (message := sub.recv(5.0)) is not None:
            got.append(message)
            if message[1].get("seq") == sent[-1]:
                break
        assert [t for t, _ in got] == [TOPIC_CLEAN] * len(sent)
        assert [p["seq"] for _, p in got] == sent
        assert clean_from_payload(got[5][1]).right == -5.0
        assert sub.lost == len(dropped) and sub.invalid == 1 and sub.received - before == len(sent)
        sock.send_multipart(encode(*clean_msg(0, 0, 0)))  # a restarted daemon is not loss
        sock.send_multipart(encode(*clean_msg(1, 0, 0)))
        assert sub.recv(1.0)[1]["seq"] == 0 and sub.recv(1.0)[1]["seq"] == 1
        assert sub.lost == len(dropped)
        assert sub.recv(0.05) is None


def stamped(message: tuple[str, dict], session: str, topic_seq: int) -> tuple[str, dict]:
    """A message as the daemon sends it, with its session id and per-topic count."""
    return decode(encode(message[0], {k: v for k, v in message[1].items() if k != "schema"},
                         session, topic_seq))


def test_subscriber_counts_loss_per_topic_and_sees_a_restart(pub):
    sock, endpoint = pub
    with Subscriber(endpoint, topics=("angles.", TOPIC_STATUS)) as sub:
        join(sock, sub)
        for k in range(30):
            if k not in (5, 6, 20):  # raw messages lost: seq says nothing (it is the source's)
                sock.send_multipart(encode(*stamped(raw_msg(100 + 2 * k, 1.0, 2.0), "a", k)))
            if k != 12:
                sock.send_multipart(encode(*stamped(clean_msg(k, 1.0, 2.0), "a", k)))
        for k in range(3):  # a restarted daemon: counting starts afresh, nothing is lost
            sock.send_multipart(encode(*stamped(clean_msg(k, 1.0, 2.0), "b", k)))
        got = 0
        while sub.recv(2.0) is not None:
            got += 1
            if sub.session == "b" and sub.last_seq.get(TOPIC_CLEAN) == 2:
                break
        assert got == 27 + 29 + 3
        assert sub.lost_messages == {TOPIC_RAW: 3, TOPIC_CLEAN: 1} and sub.lost == 1
        assert sub.restarts == 1


def test_subscriber_iterates_and_takes_curve_keys(tmp_path):
    server_pub, server_secret = zmq.auth.create_certificates(str(tmp_path), "server")
    _, client_secret = zmq.auth.create_certificates(str(tmp_path), "client")
    keys = load_curve_keys(server_pub, client_secret)
    with pytest.raises(ValueError, match="no secret key"):
        load_curve_keys(server_pub, server_pub)
    sock = zmq.Context.instance().socket(zmq.PUB)
    sock.setsockopt(zmq.LINGER, 0)
    public, secret = zmq.auth.load_certificate(server_secret)
    sock.curve_secretkey, sock.curve_publickey, sock.curve_server = secret, public, True
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    try:
        with Subscriber(f"tcp://127.0.0.1:{port}", topics=("",), curve=keys) as sub:
            join(sock, sub)
            for k in range(3):
                sock.send_multipart(encode(*clean_msg(k, k, k)))
            got = []
            for message in sub:
                got.append((message[0], message[1]["seq"]))
                if len(got) == 3:
                    break
            assert got == [(TOPIC_CLEAN, 0), (TOPIC_CLEAN, 1), (TOPIC_CLEAN, 2)]
    finally:
        sock.close()


def test_published_stream_through_a_subscriber_into_a_plugin(pub, tmp_path):
    sock, endpoint = pub
    plugin = load_plugin("csv", path=str(tmp_path / "live.csv"))
    messages = session(20)
    with Subscriber(endpoint, topics=plugin.topics + (TOPIC_STATUS,)) as sub:
        join(sock, sub)
        for topic, payload in messages:
            sock.send_multipart(encode(topic, payload))
        plugin.start({})
        while (message := sub.recv(5.0)) is not None:
            plugin.handle(*message)
            if message[1].get("seq") == messages[-1][1]["seq"]:
                break
    plugin.close()
    stream = read_angle_csv(tmp_path / "live.csv")
    np.testing.assert_array_equal(stream.left, [p["left"]["angle"] for _, p in messages])


# ----------------------------------------------------------------------------------- built-ins


def test_print_plain_lines_every_n(capsys):
    plugin = load_plugin("print", every="2")
    feed(plugin, session(12))
    plugin.handle(TOPIC_EVENT, {"schema": 1, "event": "source_lost"})
    plugin.close()
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:4] == ["seq", "time", "s", "left"]
    rows = lines[1:-1]
    assert [int(r.split()[0]) for r in rows] == [0, 2, 4, 6, 8, 10]
    assert rows[5].split()[2:5] == ["30.2", "35.0", "-"] and rows[5].split()[6] == "L"
    assert rows[0].split()[6] == "-" and float(rows[0].split()[7]) > 0
    assert lines[-1].startswith("# event") and "source_lost" in lines[-1]


def test_print_redraws_in_place_on_a_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    monkeypatch.setattr(sys, "stdout", out)
    plugin = load_plugin("print")
    feed(plugin, session(3))
    plugin.close()
    text = out.getvalue()
    assert text.count("\n") == 2  # the header, and the final newline at close
    assert text.count("\r\x1b[K") == 3


def test_jsonl_writes_every_message_flushed(tmp_path):
    path = tmp_path / "all.jsonl"
    plugin = load_plugin("jsonl", path=str(path))
    messages = [raw_msg(0, 10.0, math.nan), *session(3), (TOPIC_EVENT, {"schema": 1, "event": "x"})]
    feed(plugin, messages)
    lines = [json.loads(line) for line in path.read_text().splitlines()]  # before close
    assert [line.pop("topic") for line in lines] == [t for t, _ in messages]
    assert lines == [p for _, p in messages]
    plugin.close()
    raw_only = tmp_path / "raw.jsonl"
    plugin = load_plugin("jsonl", path=str(raw_only), topics="angles.raw")
    assert plugin.topics == (TOPIC_RAW,)
    feed(plugin, [raw_msg(k, k, 2.0 * k) for k in range(4)] + session(2))
    plugin.close()
    frames = list(read_capture(raw_only))  # a raw capture replays
    assert [f.seq for f in frames] == [0, 1, 2, 3] and frames[3].right == 6.0


def test_csv_reads_back_as_an_angle_stream(tmp_path):
    path, raw = tmp_path / "clean.csv", tmp_path / "raw.csv"
    plugin = load_plugin("csv", path=str(path), raw=str(raw))
    messages = [m for m in session(40) if m[1]["seq"] != 25]  # a lost frame stays a frame gap
    messages[7][1]["right"]["angle"] = None
    feed(plugin, messages)
    plugin.handle(*clean_msg(3, 1.0, 1.0))  # a restarted daemon: skipped, the file stays valid
    stream = read_angle_csv(path)  # before close: flushed per frame
    expect = [p for _, p in messages]
    np.testing.assert_array_equal(stream.frame, [p["seq"] for p in expect])
    np.testing.assert_array_equal(stream.time, [round(p["capture_time"], 9) for p in expect])
    np.testing.assert_array_equal(stream.left, [p["left"]["angle"] for p in expect])
    right = [math.nan if p["right"]["angle"] is None else p["right"]["angle"] for p in expect]
    np.testing.assert_array_equal(stream.right, right)
    plugin.close()
    assert path.read_text().splitlines()[0] == "frame,time,left,right" and plugin.skipped == 1
    raw_stream = read_angle_csv(raw)
    raw_left = [math.nan if p["left"]["raw"] is None else p["left"]["raw"] for p in expect]
    np.testing.assert_array_equal(raw_stream.left, raw_left)
    assert np.isnan(raw_stream.left[10:15]).all()


def test_csv_after_a_daemon_restart_goes_on_in_a_new_file_and_never_splices(tmp_path):
    path, raw = tmp_path / "take.csv", tmp_path / "take_raw.csv"
    path.write_text("keep me\n")
    plugin = load_plugin("csv", path=str(path), raw=str(raw))
    plugin.start({})
    plugin.close()
    assert path.read_text() == "keep me\n" and not raw.exists()  # nothing came: untouched
    plugin = load_plugin("csv", path=str(path), raw=str(raw))
    first = [stamped(m, "aaa", k) for k, m in enumerate(session(30))]
    second = [stamped(m, "bbb", k) for k, m in enumerate(session(10))]
    feed(plugin, first + second)
    plugin.close()
    assert plugin.files == 2 and plugin.skipped == 0
    np.testing.assert_array_equal(read_angle_csv(path).frame, np.arange(30))
    np.testing.assert_array_equal(read_angle_csv(tmp_path / "take-2.csv").frame, np.arange(10))
    np.testing.assert_array_equal(read_angle_csv(tmp_path / "take_raw-2.csv").frame, np.arange(10))


def test_a_take_plugin_writes_each_daemon_session_to_its_own_file(tmp_path):
    plugin = load_plugin("plot", path=str(tmp_path / "p.png"))
    feed(plugin, [stamped(m, "aaa", k) for k, m in enumerate(session(30))]
         + [stamped(m, "bbb", k) for k, m in enumerate(session(10))])
    assert (tmp_path / "p.png").is_file() and not (tmp_path / "p-2.png").exists()
    plugin.close()
    assert (tmp_path / "p-2.png").is_file() and plugin.takes == 2


def _replay_messages(stream30: np.ndarray, upto: int | None = None) -> list[tuple[str, dict]]:
    """A 'cleaned' version of the source's own 30-fps elbows (smooth and different)."""
    n = len(stream30) if upto is None else upto
    cleaned = 0.8 * np.nan_to_num(stream30) + 5.0
    return [clean_msg(k, cleaned[k, 0], cleaned[k, 1], stream30[k, 0], stream30[k, 1])
            for k in range(n)]


@pytest.fixture(scope="module")
def cmu07() -> Path:
    if not (CMU07 / "07_01.amc").is_file():
        pytest.skip(f"{CMU07} is absent: the shared data folder is not beside this clone")
    return CMU07


def test_amc_writes_the_source_with_cleaned_elbows(cmu07, tmp_path):
    source, asf = cmu07 / "07_01.amc", cmu07 / "07.asf"
    grid = to_rate(native_stream(source, asf=asf, fps=120.0), 30.0)
    stream30 = np.column_stack([grid.left, grid.right])
    out = tmp_path / "clean.amc"
    plugin = load_plugin("amc", source=str(source), asf=str(asf), fps="120", path=str(out))
    messages = _replay_messages(stream30)
    feed(plugin, messages)
    plugin.close()
    skeleton = read_asf(asf)
    before, after = read_amc(source, skeleton), read_amc(out, skeleton)
    assert list(before.channels) == list(after.channels) and after.comments == before.comments
    np.testing.assert_array_equal(before.frames, after.frames)
    for name in before.channels:
        if name not in ("lradius", "rradius"):
            np.testing.assert_array_equal(before.channels[name], after.channels[name])
    cleaned = np.array([[p["left"]["angle"], p["right"]["angle"]] for _, p in messages])
    source120 = native_stream(source, asf=asf, fps=120.0)
    values = np.column_stack([source120.left, source120.right])
    curve = correction_back(values, 120.0, stream30, cleaned)
    np.testing.assert_allclose(after.channels["lradius"][:, 0], curve[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(after.channels["rradius"][:, 0], curve[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(curve[::4], cleaned[:len(curve[::4])])  # grid frames: the stream
    # the last source frames (after the last grid frame) keep the correction, not a held value
    tail = values[-3:] - values[-4] + cleaned[-1]
    np.testing.assert_allclose(curve[-3:], tail, atol=1e-12)
    changed = [a.split()[0] for a, b in zip(source.read_text().split("\n"),
                                            out.read_text().split("\n"), strict=True) if a != b]
    assert set(changed) == {"lradius", "rradius"}  # the text of every other line is as it was


def test_amc_keeps_the_source_where_the_stream_said_nothing(cmu07, tmp_path):
    source = cmu07 / "07_01.amc"
    grid = to_rate(native_stream(source, fps=120.0), 30.0)
    out = tmp_path / "half.amc"
    plugin = load_plugin("amc", source=str(source), fps="120", path=str(out))
    half = len(grid) // 2
    feed(plugin, _replay_messages(np.column_stack([grid.left, grid.right]), upto=half))
    plugin.close()
    skeleton = read_asf(cmu07 / "07.asf")
    before, after = read_amc(source, skeleton), read_amc(out, skeleton)
    tail = slice(half * 4, None)  # 120 fps: source frame 4k is grid frame k
    np.testing.assert_array_equal(before.channels["lradius"][tail], after.channels["lradius"][tail])
    assert not np.array_equal(before.channels["lradius"][:half * 4],
                              after.channels["lradius"][:half * 4])


def test_amc_options_are_checked(cmu07, tmp_path):
    with pytest.raises(PluginError, match="needs source"):
        load_plugin("amc")
    with pytest.raises(PluginError, match="no option"):
        load_plugin("amc", source=str(cmu07 / "07_01.amc"), fsp="120")
    with pytest.raises(PluginError, match="fps"):
        load_plugin("amc", source=str(cmu07 / "07_01.amc"), fps="fast")


def test_bvh_writes_the_source_with_cleaned_elbows(cmu07, tmp_path):
    skeleton = read_asf(cmu07 / "07.asf")
    motion = read_amc(cmu07 / "07_02.amc", skeleton)
    short = AmcMotion(motion.frames[:240], {k: v[:240] for k, v in motion.channels.items()},
                      motion.angle_unit)
    source = tmp_path / "in.bvh"
    write_bvh(amc_to_bvh(skeleton, short, 120.0), source)
    grid = to_rate(native_stream(source), 30.0)
    out = tmp_path / "out.bvh"
    plugin = load_plugin("bvh", source=str(source), path=str(out))
    messages = _replay_messages(np.column_stack([grid.left, grid.right]))
    feed(plugin, messages)
    plugin.close()
    before, after = read_bvh(source), read_bvh(out)
    keep = np.ones(before.n_channels, dtype=bool)
    for side in ("left", "right"):
        keep[before.channel_index(find_arm(before, side)[1])] = False
    np.testing.assert_array_equal(before.motion[:, keep], after.motion[:, keep])
    cleaned = np.array([[p["left"]["angle"], p["right"]["angle"]] for _, p in messages])
    values = np.column_stack([native_stream(source).left, native_stream(source).right])
    curve = correction_back(values, 120.0, np.column_stack([grid.left, grid.right]), cleaned)
    elbows = elbows_from_bvh(after)
    np.testing.assert_allclose(elbows["left"], curve[:, 0], atol=1e-6)
    np.testing.assert_allclose(elbows["right"], curve[:, 1], atol=1e-6)


def test_osc_sends_the_documented_addresses():
    from pythonosc.osc_server import ThreadingOSCUDPServer

    got: list[tuple[str, tuple]] = []
    dispatcher = Dispatcher()
    dispatcher.set_default_handler(lambda address, *args: got.append((address, args)))
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        plugin = load_plugin("osc", port=str(server.server_address[1]))
        feed(plugin, [clean_msg(7, 30.5, 45.25, math.nan, 45.0), raw_msg(8, 1.0, 2.0)])
        plugin.close()
        deadline = time.monotonic() + 5.0
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        server.shutdown()
        server.server_close()
    received = dict(got)
    assert len(got) == 6  # no /mocap/elbow/left/raw: that sample is missing
    assert received == {"/mocap/elbow/left": (30.5,), "/mocap/elbow/left/filled": (1,),
                        "/mocap/elbow/right": (45.25,), "/mocap/elbow/right/raw": (45.0,),
                        "/mocap/elbow/right/filled": (0,), "/mocap/seq": (7,)}


class _Bundles(Dispatcher):
    """A python-osc dispatcher that also keeps each packet as python-osc decodes it."""

    def __init__(self) -> None:
        super().__init__()
        self.packets: list[OscBundle | OscMessage] = []
        self.set_default_handler(lambda address, *args: None)

    def call_handlers_for_packet(self, data: bytes, client_address: tuple[str, int]) -> list:
        self.packets.append(OscBundle(data) if OscBundle.dgram_is_bundle(data) else OscMessage(data))
        return super().call_handlers_for_packet(data, client_address)


def test_osc_bundles_carry_a_replays_every_frame_with_its_time_tag(tmp_path):
    """bundle=1: one bundle per frame of a real replay, the documented messages inside, the frame's
    arrival time (publish_time - latency) as its time tag; a real python-osc server receives them.

    Paced at the take's real rate as a camera is: UDP drops what a receiver cannot take in time
    (a fast replay's burst of bundles can overflow its socket buffer)."""
    dispatcher = _Bundles()
    server = BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        plugin = load_plugin("osc", port=str(server.server_address[1]), bundle="1")
        frames = replay_to_plugins([plugin], short_session(tmp_path))
        deadline = time.monotonic() + 10.0
        while len(dispatcher.packets) < len(frames) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        server.shutdown()
        server.server_close()
    assert len(frames) == 120 and len(dispatcher.packets) == len(frames)
    assert all(isinstance(packet, OscBundle) for packet in dispatcher.packets)
    filled = 0
    for bundle, payload in zip(dispatcher.packets, frames, strict=True):
        got = [(m.address, *m.params) for m in bundle]
        as_sent = [(f"/mocap{address}", float(np.float32(v)) if isinstance(v, float) else v)
                   for address, v in frame_messages(payload)]  # OSC floats are 32-bit
        assert got == as_sent
        assert got[-1] == ("/mocap/seq", payload["seq"])
        assert bundle.timestamp == pytest.approx(payload["publish_time"] - payload["latency"],
                                                 abs=1e-5)
        filled += ("/mocap/elbow/left/filled", 1) in got
    assert filled > 0  # the sample session has gaps: filled flags travel too
    times = [bundle.timestamp for bundle in dispatcher.packets]
    assert times == sorted(times)
    with pytest.raises(PluginError, match="bundle"):
        load_plugin("osc", bundle="yes")


def test_capture_times_move_to_the_target_clock_by_the_first_arrival():
    payload = {"capture_time": 2.0, "publish_time": 1000.7, "latency": 0.7}
    # arrival on the wall clock 1000.0, which is 5 s ago; the target clock reads 50 now
    assert clock_offset(payload, wall_now=1005.0, clock_now=50.0) == pytest.approx(50.0 - 5.0 - 2.0)
    now = time.time()
    clock = CaptureClock(lambda: time.time() - now + 100.0)  # a clock 100 s in from "now"
    first = clock.stamp({"capture_time": 10.0, "publish_time": now, "latency": 0.5})
    assert first == pytest.approx(100.0 - 0.5, abs=1e-3)  # the arrival, on that clock
    later = clock.stamp({"capture_time": 10.5, "publish_time": now + 9.0, "latency": 3.0})
    assert later - first == 0.5  # the capture spacing, whatever the latency or publish time
    again = clock.stamp({"capture_time": 0.0, "publish_time": now, "latency": 0.5})
    assert again == pytest.approx(first, abs=1e-3)  # a restarted source: anchored afresh
    wall = CaptureClock()
    ns = [wall.stamp_ns({"capture_time": k / 30, "publish_time": now, "latency": 0.1})
          for k in range(90)]
    assert [b - a for a, b in zip(ns, ns[1:], strict=False)] == [
        round((k + 1) / 30 * 1e9) - round(k / 30 * 1e9) for k in range(89)]


def test_plot_writes_a_png(tmp_path):
    path = tmp_path / "take.png"
    plugin = load_plugin("plot", path=str(path), width="800")
    feed(plugin, [m for m in session(60) if m[1]["seq"] not in (40, 41)])
    plugin.close()
    image = cv2.imread(str(path))
    assert image is not None and image.shape == (30 + 2 * (260 + 50), 800, 3)
    assert (image < 250).any()  # something was drawn


# ------------------------------------------------------------------------------------ registry


def test_unknown_plugin_lists_the_known_ones():
    with pytest.raises(PluginError) as err:
        load_plugin("nope")
    builtins = {"amc", "bvh", "csv", "foxglove", "jsonl", "lsl", "osc", "plot", "print"}
    for name in builtins:
        assert name in str(err.value)
    assert set(available_plugins()) >= builtins
    with pytest.raises(PluginError, match="cannot import"):
        load_plugin("no_such_module_here:Thing")
    with pytest.raises(PluginError, match="not a plugin class"):
        load_plugin("json:dumps")


def test_parse_options():
    assert parse_options(["path=out.csv", "every=2", "expr=a=b", "empty="]) == {
        "path": "out.csv", "every": "2", "expr": "a=b", "empty": ""}
    for bad in (["path"], ["=x"], ["a=1", "a=2"], ["two words=1"]):
        with pytest.raises(PluginError):
            parse_options(bad)
    with pytest.raises(PluginError, match="every"):
        load_plugin("print", every="0")


def _check_peak(plugin, capsys) -> None:
    feed(plugin, [clean_msg(k, 10.0 * k, 0.5, 0, 0) for k in range(4)])
    plugin.close()
    out = capsys.readouterr().out
    assert "seq 2: left elbow peak 20.0 deg" in out and "seq 1:" not in out
    assert "peak flexion: left 20.0 deg, right 0.0 deg" in out


def test_example_plugin_loads_as_module_class(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    plugin = load_plugin("mocapfilter_peak:PeakPlugin", step="15")
    assert plugin.name == "peak" and plugin.topics == (TOPIC_CLEAN,)
    _check_peak(plugin, capsys)


def test_example_plugin_loads_from_its_entry_point(monkeypatch, tmp_path, capsys):
    """As if installed: a dist-info with the pyproject's entry point, found by importlib.metadata."""
    info = tmp_path / "mocapfilter_peak-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mocapfilter-peak\nVersion: 0.1.0\n")
    declared = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]["entry-points"]
    lines = [f"{name} = {value}" for name, value in declared["mocapfilter.plugins"].items()]
    (info / "entry_points.txt").write_text("[mocapfilter.plugins]\n" + "\n".join(lines) + "\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(EXAMPLE))
    assert available_plugins()["peak"] == "mocapfilter_peak:PeakPlugin"
    plugin = load_plugin("peak", step="15")
    _check_peak(plugin, capsys)
    with pytest.raises(PluginError, match="no option"):
        load_plugin("peak", stpe="1")


def test_docs_show_the_tested_example():
    text = DOCS.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.DOTALL)
    assert (EXAMPLE / "mocapfilter_peak.py").read_text() in blocks
    assert 'peak = "mocapfilter_peak:PeakPlugin"' in text
