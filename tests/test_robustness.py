"""The daemon against hostile local clients, on real sockets with bounded loops: control requests
that are huge, deep, malformed or fuzzed (hypothesis), a client flooding requests it never reads,
subscriptions of many megabytes, recording names that try to leave the recordings folder, and a
recording that runs out of disk. Each gets an error reply or a counted, reported failure; the
daemon keeps serving and the stream keeps flowing."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT, TOPIC_RAW, TOPIC_STATUS
from tests.daemonkit import Collector, Running, config_for, free_port, request


@pytest.fixture(scope="module")
def looping(model, tmp_path_factory):
    """A daemon replaying the sample session in a loop at 30 fps, for the whole module."""
    folder = tmp_path_factory.mktemp("rec")
    config = config_for(fast=False, source={"loop": True}, daemon={"recordings_dir": str(folder)})
    running = Running(config, model)
    with running as daemon:
        yield daemon, folder
    assert not running.thread.is_alive()


def dealer(context, endpoint: str) -> zmq.Socket:
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    return sock


def ask(sock: zmq.Socket, frames: list[bytes], timeout_ms: int = 3000) -> dict:
    """Send one request as a REQ client would ([b"", body]); the decoded reply."""
    sock.send_multipart(frames)
    assert sock.poll(timeout_ms), "no reply"
    reply = sock.recv_multipart()
    assert reply[0] == b"" and len(reply) == 2, reply
    return json.loads(reply[1])


def still_serving(daemon, context) -> None:
    assert request(context, daemon.control_endpoint, {"cmd": "status"})["ok"]
    frames = daemon.stats.frames_in
    deadline = time.monotonic() + 3
    while daemon.stats.frames_in == frames and time.monotonic() < deadline:
        time.sleep(0.02)
    assert daemon.stats.frames_in > frames, "the stream stopped"


# ------------------------------------------------------------------ control requests


@pytest.mark.parametrize("body, words", [
    (b"[" * 2000 + b"]" * 2000, "brackets"),  # 4 KB, 2000 deep: never reaches the parser
    (b'{"cmd": "status", "x": ' + b"[" * 40 + b"]" * 40 + b"}", "brackets"),
    (b'{"cmd": "status", "pad": "' + b"x" * 70_000 + b'"}', "larger than"),
    (b"\xff\xfe\x00", "not UTF-8 JSON"),
    (b'{"cmd": "status"', "not UTF-8 JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"cmd": null}', "JSON object"),
    (b'{"cmd": "explode"}', "unknown cmd"),
    (b'{"cmd": "record_start", "path": 5}', "record_start needs"),
    (b'{"cmd": "status", "cmd": "info", "n": 1e999}', ""),  # duplicate keys, inf: parsed, fine
    (b"", "one frame"),
])
def test_every_bad_request_is_an_error_reply(looping, context, body, words):
    daemon, _ = looping
    sock = dealer(context, daemon.control_endpoint)
    reply = ask(sock, [b"", body])
    if words:
        assert reply["ok"] is False and words in reply["error"]
    sock.close()
    still_serving(daemon, context)


def test_malformed_envelopes_get_a_reply_or_nothing_and_the_daemon_serves_on(looping, context):
    daemon, _ = looping
    sock = dealer(context, daemon.control_endpoint)
    assert ask(sock, [b"", b"a", b"b"])["ok"] is False  # two bodies
    sock.send_multipart([b'{"cmd": "status"}'])  # a DEALER without the delimiter
    assert sock.poll(3000) and json.loads(sock.recv_multipart()[0])["ok"]
    sock.send_multipart([b"x"] * 1000)  # a thousand frames: read, answered, forgotten
    assert sock.poll(3000)
    sock.recv_multipart()
    sock.close()
    big = dealer(context, daemon.control_endpoint)  # beyond ZMQ_MAXMSGSIZE: cut off by ZeroMQ
    big.send_multipart([b"", b"x" * 200_000])
    assert not big.poll(500)
    big.close()
    still_serving(daemon, context)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(
    st.binary(max_size=300),
    st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=20),
                 lambda inner: st.lists(inner, max_size=4)
                 | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=20
                 ).map(lambda v: json.dumps(v).encode()),
    st.dictionaries(st.sampled_from(["cmd", "path", "x"]),
                    st.sampled_from(["status", "info", "help", "record_stop", "start", "",
                                     "../x.jsonl", 3, None, [], {}]), max_size=3
                    ).map(lambda v: json.dumps(v).encode()),
))
def test_fuzzed_control_requests_always_get_a_json_reply(looping, body):
    daemon, _ = looping
    ctx = zmq.Context.instance()
    sock = dealer(ctx, daemon.control_endpoint)
    try:
        reply = ask(sock, [b"", body])
        assert reply["ok"] in (True, False)
        assert reply["ok"] or reply["error"]
    finally:
        sock.close()
    request(ctx, daemon.control_endpoint, {"cmd": "record_stop"})  # if the fuzz started one
    assert daemon.state == "running"


def test_a_client_flooding_requests_it_never_reads_does_not_slow_the_stream(model, context):
    config = config_for(fast=False, source={"loop": True})
    with Running(config, model) as daemon:
        sub = Collector(context, daemon.pub_endpoint, topics=(TOPIC_CLEAN,))
        time.sleep(1.0)  # the cleaner's latency has passed: cleaned frames flow at 30 fps
        stop = threading.Event()

        def flood() -> None:
            sock = dealer(context, daemon.control_endpoint)
            sock.setsockopt(zmq.SNDTIMEO, 100)
            while not stop.is_set():
                with contextlib.suppress(zmq.Again):
                    sock.send_multipart([b"", b'{"cmd": "info"}'])
            sock.close()

        threads = [threading.Thread(target=flood) for _ in range(2)]
        start_count = len(sub.of(TOPIC_CLEAN))
        start = time.monotonic()
        for t in threads:
            t.start()
        time.sleep(2.0)
        got = len(sub.of(TOPIC_CLEAN)) - start_count
        seconds = time.monotonic() - start
        stop.set()
        for t in threads:
            t.join(5)
        sub.close()
        assert request(context, daemon.control_endpoint, {"cmd": "status"})["ok"]
    assert got / seconds > 25, f"{got / seconds:.1f} cleaned frames/s during the flood"


# ------------------------------------------------------------------ subscriptions

PR_SET_PDEATHSIG = 1  # prctl(2): the signal a child gets when its parent dies
DAEMON_CHILD = """
import sys
from mocapfilter.daemon.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def _daemon_process(tmp_path: Path, *args: str, limit_bytes: int | None = None
                    ) -> tuple[subprocess.Popen, str, str]:
    pub, control = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[network]\npub = "{pub}"\ncontrol = "{control}"\nheartbeat_s = 0.2\n'
                   f'[daemon]\nrecordings_dir = "{tmp_path / "rec"}"\n')

    def limit() -> None:
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)  # dies with this process
        if limit_bytes is not None:  # a full disk for every file this process writes
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    proc = subprocess.Popen([sys.executable, "-c", DAEMON_CHILD, "--config", str(cfg), *args],
                            preexec_fn=limit, stderr=subprocess.PIPE, text=True)
    return proc, pub, control


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        code = proc.wait(20)
    finally:
        proc.kill()
    return code, proc.stderr.read()


def zmtp_subscribe(endpoint: str, topic: bytes) -> socket.socket:
    """A SUB peer written by hand (ZMTP 3.0, NULL mechanism) that sends one subscription of any
    size: libzmq's own SUB/XSUB keep a subscription in a trie and crash on 10 MB ones themselves."""
    host, port = endpoint.removeprefix("tcp://").rsplit(":", 1)
    sock = socket.create_connection((host, int(port)), timeout=5)
    sock.sendall(b"\xff" + b"\x00" * 8 + b"\x7f\x03\x00" + b"NULL".ljust(20, b"\x00")
                 + b"\x00" * 32)
    ready = b"\x05READY" + b"\x0bSocket-Type" + (3).to_bytes(4, "big") + b"SUB"
    sock.sendall(bytes([0x04, len(ready)]) + ready)
    body = b"\x01" + topic
    with contextlib.suppress(OSError):  # the daemon cut it off mid-way: that is the point
        sock.sendall(b"\x02" + len(body).to_bytes(8, "big") + body)
    return sock


def test_subscriptions_of_many_megabytes_do_not_bloat_the_daemon(tmp_path, context):
    proc, pub, control = _daemon_process(tmp_path, "replay", "--loop", "--wait-for-subscribers",
                                         "1")
    try:
        sub = Collector(context, pub, topics=(TOPIC_RAW,))
        assert sub.wait_for(lambda c: len(c.of(TOPIC_RAW)) > 30, timeout=30)
        before = _rss_mb(proc.pid)
        hostile = [zmtp_subscribe(pub, b"a" * (10 << 20)) for _ in range(8)]  # 8 x 10 MB
        time.sleep(1.0)
        after = _rss_mb(proc.pid)
        count = len(sub.of(TOPIC_RAW))
        assert sub.wait_for(lambda c: len(c.of(TOPIC_RAW)) > count + 20, timeout=5)
        for h in hostile:
            h.close()
        sub.close()
        assert proc.poll() is None
    finally:
        code, err = _stop(proc)
    assert code == 0, err
    assert after - before < 30, f"RSS {before:.0f} -> {after:.0f} MB"


# ------------------------------------------------------------------ recordings


@pytest.mark.parametrize("name", [
    "../escape.jsonl", "/tmp/abs.jsonl", "/proc/self/fd/1", "sub/take.jsonl", "take.txt",
    ".hidden.jsonl", "..jsonl", "a" * 200 + ".jsonl", "take.jsonl\x00.mcap", "",
])
def test_record_start_refuses_names_that_leave_the_folder(looping, context, tmp_path, name):
    daemon, folder = looping
    before = sorted(p.name for p in folder.iterdir())
    reply = request(context, daemon.control_endpoint, {"cmd": "record_start", "path": name})
    assert reply["ok"] is False and reply["error"]
    assert sorted(p.name for p in folder.iterdir()) == before
    assert not (folder.parent / "escape.jsonl").exists() and not Path("/tmp/abs.jsonl").exists()


def test_record_start_never_overwrites_nor_follows_a_link(looping, context, tmp_path):
    daemon, folder = looping
    (folder / "kept.jsonl").write_text("mine\n")
    outside = tmp_path / "outside.jsonl"
    (folder / "link.jsonl").symlink_to(outside)
    for name in ("kept.jsonl", "link.jsonl"):
        reply = request(context, daemon.control_endpoint, {"cmd": "record_start", "path": name})
        assert reply["ok"] is False and "exists" in reply["error"], reply
    assert (folder / "kept.jsonl").read_text() == "mine\n" and not outside.exists()
    reply = request(context, daemon.control_endpoint, {"cmd": "record_start", "path": "new.jsonl"})
    assert reply["ok"] and reply["path"] == str(folder / "new.jsonl")
    assert request(context, daemon.control_endpoint, {"cmd": "record_stop"})["ok"]


def test_a_recording_that_runs_out_of_disk_is_an_event_and_the_stream_goes_on(tmp_path, context):
    """The daemon as its own process with a file size limit: its recording's writes fail as on a
    full disk (EFBIG), while the stream and the control socket go on."""
    proc, pub, control = _daemon_process(tmp_path, "replay", "--fast", "--paused", "--keep-running",
                                         limit_bytes=20_000)
    try:
        sub = Collector(context, pub, topics=(TOPIC_RAW, TOPIC_EVENT, TOPIC_STATUS))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the daemon is up once it answers
            try:
                request(context, control, {"cmd": "status"}, timeout_ms=500)
                break
            except zmq.Again:
                continue
        # a heartbeat arrived: the subscription has reached the daemon, so no frame passes it by
        assert sub.wait_for(lambda c: len(c.of(TOPIC_STATUS)) > 0, timeout=30)
        assert request(context, control, {"cmd": "record_start", "path": "take.jsonl"})["ok"]
        assert request(context, control, {"cmd": "start"})["ok"]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the replay ends, the recording having failed
            status = request(context, control, {"cmd": "status"})
            if status["source"]["state"] == "ended":
                break
            time.sleep(0.1)
        events = lambda c: [p["event"] for p in c.of(TOPIC_EVENT)]  # noqa: E731
        assert sub.wait_for(lambda c: "source.ended" in events(c), timeout=10), (
            status, events(sub), len(sub.of(TOPIC_RAW)))
        status = request(context, control, {"cmd": "status"})
        sub.close()
    finally:
        code, err = _stop(proc)
    assert code == 0, err
    failed = next(p for p in sub.of(TOPIC_EVENT) if p["event"] == "recording.failed")
    assert "take.jsonl" in failed["detail"] and "File too large" in failed["detail"]
    assert status["recording"] is None and status["frames_in"] == 600
    assert [p["seq"] for p in sub.of(TOPIC_RAW)] == list(range(600))
    assert os.path.getsize(tmp_path / "rec" / "take.jsonl") <= 20_000
