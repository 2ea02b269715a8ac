"""The foxglove plugin: a WebSocket client speaking Foxglove's protocol (the ``websockets``
package) receives every frame of a real replay and decodes each message with the schema the server
advertised, as the Foxglove app does (protobuf from the advertised FileDescriptorSet, JSON)."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
import sys
import threading

import pytest

pytest.importorskip("foxglove", reason="the foxglove extra (foxglove-sdk) is not installed")
websockets = pytest.importorskip("websockets", reason="websockets (the dev extra) is not installed")

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

from mocapfilter.daemon.plugins import PluginError, load_plugin  # noqa: E402
from mocapfilter.daemon.plugins.foxglove import (  # noqa: E402
    ANGLES_SCHEMA,
    TOPIC_ANGLES_CLEAN,
    TOPIC_JOINTS_CLEAN,
    TOPIC_JOINTS_RAW,
)
from tests.daemonkit import replay_to_plugins, short_session  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's, and the older name
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64 ns), payload


def _decoder(channel: dict):
    """bytes -> a dict, from what the server advertised for the channel."""
    if channel["encoding"] == "json":
        return json.loads
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    if channel["schemaName"] != "foxglove.JointStates":
        return cls.FromString  # the protobuf message itself

    def decode(data: bytes) -> dict:
        message = cls.FromString(data)
        joints = {j.name: j.position for j in message.joints}
        return {"ns": message.timestamp.seconds * 1_000_000_000 + message.timestamp.nanos,
                "joints": joints}
    return decode


class Client:
    """A Foxglove WebSocket client in a thread: once ``channels`` are advertised, subscribes to
    every one (to ``last`` in a second request, after the others) and keeps (topic, log time,
    decoded message) of every message."""

    def __init__(self, port: int, channels: int = 3, last: str | None = None) -> None:
        self.port, self.expect, self.last = port, channels, last
        self.channels: dict[int, dict] = {}
        self.got: list[tuple[str, int, dict]] = []
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()

    async def _run(self) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{self.port}",
                                      subprotocols=SUBPROTOCOLS) as ws:
            decoders = {}
            while not self.stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.1)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:  # the plugin stopped its server at the end
                    return
                if isinstance(raw, str):
                    op = json.loads(raw)
                    if op["op"] == "advertise":
                        for channel in op["channels"]:
                            self.channels[channel["id"]] = channel
                            decoders[channel["id"]] = _decoder(channel)
                        if len(self.channels) == self.expect:
                            ids = sorted(self.channels, key=lambda c: self.channels[c]["topic"]
                                         == self.last)  # False first: ``last`` at the end
                            for group in (ids[:-1], ids[-1:]) if self.last else (ids,):
                                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                    {"id": cid, "channelId": cid} for cid in group]}))
                            self.subscribed.set()
                    continue
                assert raw[0] == MESSAGE_DATA
                sub, log_time = struct.unpack_from("<IQ", raw, 1)
                self.got.append((self.channels[sub]["topic"], log_time, decoders[sub](raw[13:])))


def test_a_websocket_client_receives_every_frame_of_a_replay(tmp_path):
    plugin = load_plugin("foxglove", port="0")
    client = Client(plugin.port)
    try:
        assert client.subscribed.wait(10), "the server never advertised its channels"
        for _ in range(100):  # the server takes the subscription in its own time
            if plugin.clean.has_sinks() and plugin.angles.has_sinks():
                break
            threading.Event().wait(0.05)
        frames = replay_to_plugins([plugin], short_session(tmp_path))
    finally:
        client.stop.set()
        client.thread.join(5)
    advertised = {c["topic"]: c for c in client.channels.values()}
    assert advertised[TOPIC_JOINTS_CLEAN]["schemaName"] == "foxglove.JointStates"
    assert advertised[TOPIC_JOINTS_RAW]["schemaName"] == "foxglove.JointStates"
    assert json.loads(advertised[TOPIC_ANGLES_CLEAN]["schema"]) == ANGLES_SCHEMA
    by_topic = {topic: [(t, m) for name, t, m in client.got if name == topic]
                for topic in advertised}
    assert len(frames) == 120 and all(len(v) == len(frames) for v in by_topic.values())
    for k, payload in enumerate(frames):
        log_time, angles = by_topic[TOPIC_ANGLES_CLEAN][k]
        assert angles == {key: v for key, v in payload.items() if key != "schema"}
        clean_time, clean = by_topic[TOPIC_JOINTS_CLEAN][k]
        raw_time, raw = by_topic[TOPIC_JOINTS_RAW][k]
        assert log_time == clean_time == raw_time == clean["ns"] == raw["ns"]
        for side in ("left", "right"):
            assert clean["joints"][f"{side}_elbow"] == math.radians(payload[side]["angle"])
            if payload[side]["raw"] is None:
                assert f"{side}_elbow" not in raw["joints"]
            else:
                assert raw["joints"][f"{side}_elbow"] == math.radians(payload[side]["raw"])
    assert any(p["left"]["raw"] is None for p in frames)  # the gaps reached the view as gaps
    stamps = [t for t, _ in by_topic[TOPIC_ANGLES_CLEAN]]
    captures = [p["capture_time"] for p in frames]
    spacing = [(b - a) - (round(cb * 1e9) - round(ca * 1e9)) for a, b, ca, cb in
               zip(stamps, stamps[1:], captures, captures[1:], strict=False)]
    assert set(spacing) == {0}  # the capture spacing, to the nanosecond
    first = frames[0]
    assert abs(stamps[0] / 1e9 - (first["publish_time"] - first["latency"])) < 1e-3


def test_a_taken_port_and_a_bad_port_are_clear_errors():
    plugin = load_plugin("foxglove", port="0")
    try:
        with pytest.raises(PluginError, match=f"cannot serve on 127.0.0.1:{plugin.port}"):
            load_plugin("foxglove", port=str(plugin.port))
    finally:
        plugin.close()
    with pytest.raises(PluginError, match="port"):
        load_plugin("foxglove", port="70000")


def test_without_the_sdk_the_plugin_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove now raises ImportError
    with pytest.raises(PluginError, match=r"pip install 'mocapfilter\[foxglove\]'"):
        load_plugin("foxglove")
