"""Rates, clocks and values at the daemon's edge: JSONL captures, replay rates, RGB-D imports and
sessions (CRCs, metadata, clocks) give clear errors naming the file and line or frame, never a
hang, a giant allocation or a silently different frame; implausible raw angles become counted
missing samples that leave the other arm alone. Includes seeded random truncations and bit flips
of sessions and captures."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from mocapfilter.daemon.config import ConfigError, load_config
from mocapfilter.daemon.pipeline import MAX_BLOCK, MAX_INSERTED_FRAMES, Pipeline, screen
from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT, TOPIC_RAW, RawFrame
from mocapfilter.models.inference import load_model
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.replay.capture import CaptureWriter, read_capture
from mocapfilter.replay.rgbd_import import associations, import_rgbd
from mocapfilter.replay.session import SessionInfo, SessionReader, SessionWriter
from mocapfilter.replay.source import ReplaySource
from mocapfilter.skeleton.angles import drop_implausible
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.lift import Intrinsics
from mocapfilter.skeleton.resample import MAX_GAP_S
from tests.daemonkit import Collector, Running, config_for
from tests.modelkit import shipped_copies


def line(seq, t, left=10.0, right=20.0) -> str:
    return json.dumps({"schema": 1, "seq": seq, "capture_time": t, "left": {"angle": left},
                       "right": {"angle": right}})


def capture(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


# ------------------------------------------------------------------ JSONL captures


@pytest.mark.parametrize("rows, where, words", [
    ([line(0, 0.0), line(1, 0.0)], 2, "capture_time 0.0 does not increase (line 1"),
    ([line(0, 1.0), line(1, 0.5)], 2, "does not increase"),
    ([line(0, 0.0), line(0, 0.1)], 2, "seq 0 does not increase"),
    ([line(5, 0.0), line(4, 0.1)], 2, "seq 4 does not increase"),
    ([line(0, 0.0), line(1, 1e6)], 2, "jumps by 1e+06 s"),
    ([line(0, 0.0), line(10**12, 0.1)], 2, "seq jumps by 1000000000000 in 0.1 s"),
    ([line(10**19, 0.0)], 1, "seq must be an integer in 0.."),
    (['{"schema": 1, "seq": ' + "9" * 400 + ', "capture_time": 0}'], 1, "seq must be an integer"),
    ([line(-1, 0.0)], 1, "seq must be an integer"),
])
def test_a_capture_whose_clock_is_broken_names_the_line(tmp_path, rows, where, words):
    path = capture(tmp_path / "c.jsonl", rows)
    got = []
    with pytest.raises(MocapFormatError) as err:
        got.extend(read_capture(path))
    assert err.value.line == where and words in str(err.value) and "c.jsonl" in str(err.value)
    assert len(got) == where - 1  # the frames before it were read


def test_a_capture_at_an_impossible_rate_is_refused_before_replaying(tmp_path):
    path = capture(tmp_path / "fast.jsonl", [line(k, k * 1e-6) for k in range(10)])
    with pytest.raises(MocapFormatError, match=r"fast.jsonl: the capture times .* gives 1e\+06 "
                                                r"frames per second: expected a finite rate"):
        ReplaySource(path)
    slow = capture(tmp_path / "slow.jsonl", [line(k, k * 100.0) for k in range(10)])
    with pytest.raises(MocapFormatError, match="gives 0.01 frames per second"):
        ReplaySource(slow)
    for bad in (0.001, -30.0, math.nan, math.inf):
        with pytest.raises(MocapFormatError, match="--fps"):
            ReplaySource(None, fps=bad)


@pytest.mark.parametrize("value, ok", [(0.0, True), (30.0, True), (1000.0, True), (0.001, False),
                                       (-30.0, False), ("nan", False), ("inf", False)])
def test_source_fps_in_the_config_is_0_or_a_real_rate(tmp_path, value, ok):
    path = tmp_path / "c.toml"
    path.write_text(f"[source]\nsource_fps = {value}\n")
    if ok:
        assert load_config(path)["source"]["source_fps"] == float(value)
    else:
        with pytest.raises(ConfigError, match=r"\[source\].source_fps: .* out of range"):
            load_config(path)


def test_capture_truncations_and_bit_flips_give_frames_or_a_named_line(tmp_path):
    """Seeded fuzz: every cut and flipped copy of a capture reads as frames, then perhaps a
    MocapFormatError naming the file and a line; what comes before a damaged line is the
    original's."""
    source = tmp_path / "good.jsonl"
    writer = CaptureWriter(source)
    for k in range(40):
        writer.write(RawFrame(k, k / 30, 10.0 + k, 50.0 - k, 0.9, 0.8), publish_time=1.0)
    writer.close()
    data = source.read_bytes()
    original = list(read_capture(source))
    starts = [0] + [i + 1 for i, b in enumerate(data) if b == 0x0A]  # offsets of the lines
    rng = np.random.default_rng(12)
    damaged = tmp_path / "damaged.jsonl"
    for trial in range(150):
        if trial % 2:
            cut = int(rng.integers(0, len(data)))
            damaged.write_bytes(data[:cut])
            first_bad = next(n for n, s in enumerate(starts) if s > cut) - 1 if cut < len(data) \
                else len(original)
        else:
            flipped = bytearray(data)
            at = int(rng.integers(0, len(data)))
            flipped[at] ^= 1 << int(rng.integers(0, 8))
            damaged.write_bytes(bytes(flipped))
            first_bad = max(n for n, s in enumerate(starts) if s <= at)
        got: list[RawFrame] = []
        try:
            got.extend(read_capture(damaged))
        except MocapFormatError as exc:
            assert "damaged.jsonl:" in str(exc) and exc.line is not None
        assert got[:first_bad] == original[:min(first_bad, len(got))]


# ------------------------------------------------------------------ RGB-D imports


def tiny_folder(folder: Path, times: list[str]) -> Path:
    """A TUM/Bonn-layout folder of 8x6 colour + depth PNGs listed at ``times``."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    lines = ["# rgb_time rgb depth_time depth"]
    for k, t in enumerate(times):
        cv2.imwrite(str(folder / "rgb" / f"{k}.png"), np.full((6, 8, 3), 40 * k % 255, np.uint8))
        cv2.imwrite(str(folder / "depth" / f"{k}.png"), np.full((6, 8), 5000 + k, np.uint16))
        lines.append(f"{t} rgb/{k}.png {t} depth/{k}.png")
    (folder / "associations.txt").write_text("\n".join(lines) + "\n")
    return folder


INTRINSICS = Intrinsics(5.0, 5.0, 4.0, 3.0)


@pytest.mark.parametrize("times, where, words", [
    (["0.0", "0.033", "0.02"], 4, "timestamp 0.02 does not follow 0.033 (line 3)"),
    (["0.0", "0.0"], 3, "does not follow"),
    (["0.0", "5000"], 3, f"by at most {MAX_GAP_S:g} s"),
    (["0.0", "nan"], 3, "not a finite number"),
])
def test_import_refuses_times_that_go_back_or_jump(tmp_path, times, where, words):
    folder = tiny_folder(tmp_path / "f", times)
    with pytest.raises(MocapFormatError) as err:
        associations(folder)
    assert err.value.line == where and words in str(err.value) and "associations.txt" in str(err.value)


def test_import_rates_and_depth_units_are_checked(tmp_path):
    folder = tiny_folder(tmp_path / "f", ["0.0", "10.0", "20.0"])  # 0.1 fps from the timestamps
    with pytest.raises(MocapFormatError, match="associations.txt: the median step of its "
                                               "timestamps gives 0.1 frames per second"):
        import_rgbd(folder, tmp_path / "a.mcap", INTRINSICS)
    with pytest.raises(ValueError, match="--depth-units-per-m 0.0"):
        import_rgbd(folder, tmp_path / "b.mcap", INTRINSICS, depth_units_per_m=0.0)
    with pytest.raises(MocapFormatError, match="--fps gives nan"):
        import_rgbd(folder, tmp_path / "c.mcap", INTRINSICS, fps=math.nan)
    assert import_rgbd(folder, tmp_path / "d.mcap", INTRINSICS, fps=30.0) == 3


# ------------------------------------------------------------------ sessions


def synthetic_session(path: Path, n: int = 5, times=None) -> Path:
    rng = np.random.default_rng(1)
    with SessionWriter(path, SessionInfo(32, 24, 30.0, 0.001, Intrinsics(30, 30, 16, 12))) as w:
        for k in range(n):
            t = k / 30 if times is None else times[k]
            w.write(k, t, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
                    rng.integers(0, 5000, (24, 32)).astype(np.uint16),
                    RawFrame(k, t, 10.0 + k, math.nan, 0.9, 0.0))
    return path


def test_session_bit_flips_and_cuts_never_replay_a_changed_frame(tmp_path):
    """Seeded fuzz over a whole session file: after any single bit flip or cut, reading gives
    frames equal to the original's (depth, colour, times, angles), then perhaps a
    MocapFormatError naming the file; a damaged frame is found by its chunk's CRC, never
    replayed."""
    path = synthetic_session(tmp_path / "s.mcap")
    data = path.read_bytes()
    original = list(SessionReader(path).frames())
    rng = np.random.default_rng(7)
    damaged = tmp_path / "d.mcap"
    outcomes = {"error": 0, "whole": 0}
    for trial in range(120):
        if trial % 3 == 0:
            damaged.write_bytes(data[:int(rng.integers(0, len(data)))])
        else:
            flipped = bytearray(data)
            at = int(rng.integers(0, len(data)))
            flipped[at] ^= 1 << int(rng.integers(0, 8))
            damaged.write_bytes(bytes(flipped))
        got = []
        try:
            reader = SessionReader(damaged)
            got.extend(reader.frames())
            outcomes["whole"] += 1
            assert len(got) == len(original)  # read to the end without an error: all of it
        except MocapFormatError as exc:
            assert "d.mcap" in str(exc)
            outcomes["error"] += 1
        for a, b in zip(got, original, strict=False):
            assert (a.seq, a.capture_time) == (b.seq, b.capture_time)
            assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
            assert (a.angles.left, a.angles.left_confidence) == (b.angles.left,
                                                                  b.angles.left_confidence)
    assert outcomes["error"] > 60  # most damage is found (flips in index padding may not be)


def test_a_flipped_depth_pixel_is_a_crc_error_naming_the_last_good_frame(tmp_path):
    path = synthetic_session(tmp_path / "s.mcap")
    data = bytearray(path.read_bytes())
    frames = list(SessionReader(path).frames())
    needle = frames[3].depth.astype("<u2").tobytes()[:64]  # the raw depth of frame 3
    at = bytes(data).find(needle)
    if at < 0:  # LZ4 found repeats in random data after all: flip inside its chunk instead
        pytest.skip("frame 3's depth is not stored verbatim")
    data[at + 10] ^= 0x04
    path.write_bytes(bytes(data))
    got = []
    with pytest.raises(MocapFormatError, match=r"s.mcap: damaged \(CRCValidationError.*after frame "
                                               r"2; the 3 frames before it are intact"):
        got.extend(SessionReader(path).frames())
    assert len(got) == 3


def test_session_metadata_and_clock_damage_is_named(tmp_path):
    path = synthetic_session(tmp_path / "s.mcap")
    data = path.read_bytes()
    at = data.find(b"30.0")  # the fps in the metadata record (no CRC of MCAP's covers it)
    path.write_bytes(data[:at] + b"90.0" + data[at + 4:])
    with pytest.raises(MocapFormatError, match="session metadata unusable: its CRC does not match"):
        SessionReader(path)
    back = synthetic_session(tmp_path / "back.mcap", 4, times=[0.0, 0.1, 0.05, 0.2])
    got = []
    with pytest.raises(MocapFormatError, match="frame 2 at 0.050000 s does not follow frame 1"):
        got.extend(SessionReader(back).frames())
    assert len(got) == 2
    jump = synthetic_session(tmp_path / "jump.mcap", 3, times=[0.0, 0.1, 1e6])
    with pytest.raises(MocapFormatError, match=f"by at most {MAX_GAP_S:g} s"):
        list(SessionReader(jump).frames())


# ------------------------------------------------------------------ implausible angles


def test_screen_is_drop_implausible_frame_by_frame():
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.uniform(-100, 300, 400), [math.nan, math.inf, -math.inf, 1e300,
                                                           -30.0, 200.0, -30.0001, 200.0001]])
    pairs = values.reshape(-1, 2)
    frames = [(RawFrame(k, k / 30, float(a), float(b), 0.9, 0.8), 0.0)
              for k, (a, b) in enumerate(pairs)]
    out, count = screen(frames)
    want, want_count = drop_implausible(pairs)
    got = np.array([(f.left, f.right) for f, _ in out])
    np.testing.assert_array_equal(got, want)
    assert count == want_count
    for (f, _), (a, b) in zip(out, want, strict=True):
        assert (f.left_confidence == 0.0) == math.isnan(a) or math.isnan(pairs[f.seq][0])
        assert (f.right_confidence == 0.0) == math.isnan(b) or math.isnan(pairs[f.seq][1])
    plausible = [(RawFrame(k, k / 30, 20.0, math.nan), 0.0) for k in range(3)]
    assert screen(plausible) == (plausible, 0) and screen(plausible)[0] is plausible


def test_an_implausible_sample_is_a_counted_gap_that_leaves_the_other_arm_alone(tmp_path, context):
    """A capture with one left sample of 1000 deg and one of 1e300 through the daemon with the
    shipped model: published as missing, counted in the heartbeat, cleaned exactly as if those
    samples were missing, and the right arm moves by less than 0.1 deg (as for any missing left
    sample); the shipped model's own despiking would reject them too."""
    n = 300
    t = np.arange(n) / 30
    raw = np.column_stack([40 + 30 * np.sin(2 * t), 60 + 20 * np.cos(1.3 * t)])
    raw += np.random.default_rng(0).normal(0, 1, raw.shape)
    bad = raw.copy()
    bad[150, 0], bad[200, 0] = 1000.0, 1e300
    path = capture(tmp_path / "spike.jsonl", [line(k, k / 30, *bad[k]) for k in range(n)])
    model = load_model("default")
    config = config_for(path, daemon={"wait_for_subscribers": 1})
    with Running(config, model) as daemon:
        sub = Collector(context, daemon.pub_endpoint)
        assert sub.wait_for(lambda c: any(p["event"] == "source.ended" for p in c.of(TOPIC_EVENT)))
        assert sub.wait_for(lambda c: len(c.of(TOPIC_CLEAN)) == n)
        status = daemon.status()
        sub.close()
    assert status["implausible_samples"] == 2
    published = sub.of(TOPIC_RAW)
    assert published[150]["left"] == {"angle": None, "confidence": 0.0}
    assert published[200]["left"]["angle"] is None and published[151]["left"]["angle"] == bad[151, 0]
    got = np.array([[p["left"]["angle"], p["right"]["angle"]] for p in sub.of(TOPIC_CLEAN)])
    gaps = bad.copy()
    gaps[[150, 200], 0] = np.nan
    np.testing.assert_allclose(got, model.clean(gaps), atol=KERNEL_TOLERANCE, rtol=0)
    assert np.abs(got[:, 1] - model.clean(raw)[:, 1]).max() < 0.1
    # unscreened, the shipped model's own despiking rejects them too (issue 11): the right arm
    # is as with those samples missing
    assert np.abs(model.clean(np.where(np.isfinite(bad), bad, 1e300))[:, 1]
                  - model.clean(gaps)[:, 1]).max() < 0.1


# ------------------------------------------------------------------ long gaps, flat memory


def test_the_grid_stops_at_its_limit_after_long_gaps_and_goes_on_where_it_stopped():
    from mocapfilter.daemon.pipeline import GridResampler

    frames = [(RawFrame(k * 100, k * 100 / 30, float(k), 0.0), 0.0) for k in range(10)]
    whole, _ = GridResampler().push_many(frames)
    grid, got = GridResampler(), []
    rest = frames
    while rest:
        out, taken = grid.push_many(rest, limit=250)
        assert 1 <= taken <= len(rest) and len(out) <= 250 + 100
        got += out
        rest = rest[taken:]
    assert got == whole and len(got) == 901


def test_a_jump_of_a_trillion_frames_is_capped_not_allocated(tmp_path_factory):
    model = shipped_copies(tmp_path_factory.mktemp("m"))["default"]
    pipe = Pipeline(model)
    start = time.monotonic()
    out = pipe.feed_many([(RawFrame(0, 0.0, 1.0, 2.0), 0.0), (RawFrame(10**12, 0.1, 1.0, 2.0), 0.0)])
    out += pipe.flush()
    assert len(out) == MAX_INSERTED_FRAMES + 1 and time.monotonic() - start < 30


def test_the_daemon_keeps_serving_a_replay_of_long_gaps(tmp_path_factory):
    """Through the daemon, a take of 10-minute gaps is published in full, in blocks of at most
    MAX_BLOCK grid frames (this one makes more than one)."""
    model = shipped_copies(tmp_path_factory.mktemp("m"))["default"]
    step = MAX_GAP_S - 1.0
    path = capture(tmp_path_factory.mktemp("c") / "gaps.jsonl",
                   [line(k * round(step * 30), k * step) for k in range(5)])
    with Running(config_for(path, network={"heartbeat_s": 60.0}), model) as daemon:
        deadline = time.monotonic() + 60
        while daemon.state != "ended" and time.monotonic() < deadline:
            threading.Event().wait(0.05)
        assert daemon.state == "ended"
        assert daemon.stats.frames_out == 4 * round(step * 30) + 1 > MAX_BLOCK
