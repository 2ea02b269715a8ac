"""The lsl plugin: a real pylsl inlet in another process receives every frame of a real replay,
with the channel labels, units, rate and capture-time stamps that LabRecorder records.

liblsl is kept on this machine's loopback for the tests (an ``lsl_api.cfg`` through ``LSLAPICFG``,
for this process and the inlet's): no discovery packet leaves it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl", reason="the lsl extra (pylsl) is not installed")

from mocapfilter.daemon.plugins import PluginError, load_plugin  # noqa: E402
from mocapfilter.daemon.plugins.lsl import CHANNELS, sample  # noqa: E402
from tests.daemonkit import replay_to_plugins, short_session  # noqa: E402

LOOPBACK_CONFIG = """\
[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
MachineAddresses = {127.0.0.1}
Interfaces = {127.0.0.1}
[lab]
KnownPeers = {127.0.0.1}
SessionID = mocapfilter-tests
"""

# The inlet: resolve the stream by its source id, print its description, then every sample with
# its time stamp, one JSON line each, until `count` samples or 10 s without one.
INLET = """
import json, sys, xml.etree.ElementTree as ET
import pylsl
source_id, count = sys.argv[1], int(sys.argv[2])
found = pylsl.resolve_byprop("source_id", source_id, timeout=20)
inlet = pylsl.StreamInlet(found[0])
root = ET.fromstring(inlet.info(timeout=10).as_xml())
channels = [{k: c.findtext(k) for k in ("label", "type", "unit")}
            for c in root.find("desc/channels").iter("channel")]
print(json.dumps({"name": root.findtext("name"), "type": root.findtext("type"),
                  "rate": float(root.findtext("nominal_srate")), "format": root.findtext("channel_format"),
                  "manufacturer": root.findtext("desc/manufacturer"), "channels": channels}), flush=True)
got = 0
while got < count:
    values, stamp = inlet.pull_sample(timeout=10)
    if values is None:
        break
    print(json.dumps([stamp, values]), flush=True)
    got += 1
"""


@pytest.fixture(scope="module", autouse=True)
def loopback_lsl(tmp_path_factory):
    """liblsl reads LSLAPICFG once, at its first use in a process: set before any stream exists."""
    config = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    config.write_text(LOOPBACK_CONFIG)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("LSLAPICFG", str(config))
        yield


def test_an_inlet_in_another_process_receives_every_frame_of_a_replay(tmp_path):
    plugin = load_plugin("lsl", stream="elbows", source_id="mocapfilter-test-replay")
    frames_expected = 120
    inlet = subprocess.Popen([sys.executable, "-c", INLET, "mocapfilter-test-replay",
                              str(frames_expected)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        assert plugin.outlet.wait_for_consumers(20), "the inlet never connected"
        offset_wall_to_lsl = pylsl.local_clock() - time.time()
        frames = replay_to_plugins([plugin], short_session(tmp_path, frames_expected))
        out, err = inlet.communicate(timeout=30)
    finally:
        inlet.kill()
    assert inlet.returncode == 0, err
    lines = out.splitlines()
    header, received = json.loads(lines[0]), [json.loads(line) for line in lines[1:]]
    assert header == {"name": "elbows", "type": "MoCap", "rate": 30.0, "format": "float32",
                      "manufacturer": "mocapfilter",
                      "channels": [{"label": label, "type": kind, "unit": unit}
                                   for label, kind, unit in CHANNELS]}
    assert len(received) == len(frames) == plugin.pushed == frames_expected
    for (_, values), payload in zip(received, frames, strict=True):
        want = np.array(sample(payload), dtype=np.float32)  # float32 channels
        np.testing.assert_array_equal(np.array(values, dtype=np.float32), want)
    filled = np.array([values[4] for _, values in received])
    raw_left = np.array([values[2] for _, values in received])
    assert filled.sum() > 0 and np.isnan(raw_left[filled == 1.0]).all()  # gaps: NaN and flagged
    stamps = np.array([stamp for stamp, _ in received])
    captures = np.array([p["capture_time"] for p in frames])
    np.testing.assert_allclose(stamps - stamps[0], captures - captures[0], rtol=0, atol=1e-9)
    first = frames[0]  # stamped at its arrival at the daemon, on the LSL clock
    assert abs(stamps[0] - (first["publish_time"] - first["latency"] + offset_wall_to_lsl)) < 1e-3


def test_a_sample_is_six_channels_with_nan_for_a_missing_raw_angle():
    missing = {"seq": 0, "capture_time": 0.0, "publish_time": 1.0, "latency": 0.5,
               "left": {"angle": 10.0, "raw": None, "filled": True},
               "right": {"angle": 20.0, "raw": 19.5, "filled": False}}
    values = sample(missing)
    assert values[:2] == [10.0, 20.0] and math.isnan(values[2]) and values[3:] == [19.5, 1.0, 0.0]


def test_without_pylsl_the_plugin_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylsl", None)  # import pylsl now raises ImportError
    with pytest.raises(PluginError, match=r"pip install 'mocapfilter\[lsl\]'"):
        load_plugin("lsl")
