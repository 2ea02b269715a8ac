"""Kinect v2 skeleton CSV: every labanotation recording in ../shared, elbows, and malformed copies."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.kinect import (
    INFERRED,
    JOINTS,
    NOT_TRACKED,
    KinectRecording,
    kinect_elbows,
    parse_kinect_csv,
    read_kinect_csv,
)
from tests.conftest import KINECT, need


@pytest.fixture
def files() -> list[Path]:
    found = sorted(need(KINECT).glob("*.csv"))
    assert found, f"no CSV files in {KINECT}"
    return found


@pytest.fixture
def joints_12s() -> Path:
    return need(KINECT / "joints_12s.csv")


def test_every_file_reads_at_30_fps(files):
    for path in files:
        rec = read_kinect_csv(path)
        n = len(path.read_text().strip().splitlines())
        assert rec.positions.shape == (n, 25, 3) and rec.states.shape == (n, 25), path.name
        assert rec.states.dtype == np.int8 and set(np.unique(rec.states)) <= {0, 1, 2}, path.name
        assert np.all(np.isfinite(rec.positions)), path.name
        assert rec.time[0] == 0.0 and np.all(np.diff(rec.time) > 0), path.name
        assert 29.5 < rec.fps < 30.5, (path.name, rec.fps)  # 100 ns ticks, ~333 000 per frame
        assert rec.path == str(path)


def test_timestamps_are_100ns_ticks(joints_12s):
    """The file named 12 s lasts 12.4 s at ~30 fps; other units would be off by powers of ten."""
    rec = read_kinect_csv(joints_12s)
    assert 12.0 < rec.time[-1] < 12.5
    assert len(JOINTS) == 25 and JOINTS[4:7] == ("ShoulderLeft", "ElbowLeft", "WristLeft")


def test_elbows_in_range_nan_only_where_untracked(files):
    for path in files:
        rec = read_kinect_csv(path)
        elbows = kinect_elbows(rec)
        for side, joints in (("left", [4, 5, 6]), ("right", [8, 9, 10])):
            angle, conf = elbows[side], elbows[f"{side}_confidence"]
            states = rec.states[:, joints]
            assert angle.shape == conf.shape == (len(rec),)
            untracked = np.any(states == NOT_TRACKED, axis=1)
            np.testing.assert_array_equal(np.isnan(angle), untracked, err_msg=path.name)
            assert np.all((angle[~untracked] >= 0) & (angle[~untracked] <= 180)), path.name
            expected = np.where(untracked, 0.0, np.where(np.any(states == INFERRED, axis=1), .5, 1))
            np.testing.assert_array_equal(conf, expected, err_msg=path.name)


def test_joints_12s_dropouts_are_inferred_right_elbow_frames(joints_12s):
    """The documented '64 elbow frames not fully tracked' are ElbowRight *inferred* (state 1).

    No joint is ever state 0 in this file, so no angle is NaN; the dropouts show up as confidence
    0.5. Counting the whole arm (shoulder, elbow, wrist) gives more frames: 89 right, 3 left.
    """
    rec = read_kinect_csv(joints_12s)
    assert len(rec) == 371
    elbow_left, elbow_right = JOINTS.index("ElbowLeft"), JOINTS.index("ElbowRight")
    assert int(np.sum(rec.states[:, elbow_right] != 2)) == 64
    assert int(np.sum(rec.states[:, elbow_left] != 2)) == 0
    assert np.all(rec.states[:, elbow_right][rec.states[:, elbow_right] != 2] == INFERRED)
    assert not np.any(rec.states == NOT_TRACKED)
    elbows = kinect_elbows(rec)
    assert not np.any(np.isnan(elbows["left"])) and not np.any(np.isnan(elbows["right"]))
    assert int(np.sum(elbows["right_confidence"] < 1)) == 89
    assert int(np.sum(elbows["left_confidence"] < 1)) == 3
    assert np.all(elbows["right_confidence"][rec.states[:, elbow_right] != 2] == 0.5)


def _arm_recording(shoulder, elbow, wrist, states=(2, 2, 2)) -> KinectRecording:
    positions = np.zeros((1, 25, 3))
    st = np.full((1, 25), 2, dtype=np.int8)
    for joints in ((4, 5, 6), (8, 9, 10)):
        positions[0, list(joints)] = [shoulder, elbow, wrist]
        st[0, list(joints)] = states
    return KinectRecording(np.zeros(1), positions, st)


@pytest.mark.parametrize(("wrist", "degrees"), [((2, 0, 0), 0.0), ((1, 1, 0), 90.0),
                                                ((1, 0, 1), 90.0), ((0, 1, 0), 135.0)])
def test_elbow_geometry_uses_shoulder_elbow_wrist(wrist, degrees):
    elbows = kinect_elbows(_arm_recording((0, 0, 0), (1, 0, 0), wrist))
    for side in ("left", "right"):
        assert elbows[side][0] == pytest.approx(degrees)
        assert elbows[f"{side}_confidence"][0] == 1.0


@pytest.mark.parametrize(("states", "nan", "confidence"), [((2, 2, 1), False, 0.5),
                                                           ((1, 1, 1), False, 0.5),
                                                           ((2, 0, 2), True, 0.0),
                                                           ((0, 1, 2), True, 0.0)])
def test_tracking_states_give_nan_and_confidence(states, nan, confidence):
    elbows = kinect_elbows(_arm_recording((0, 0, 0), (1, 0, 0), (1, 1, 0), states))
    for side in ("left", "right"):
        assert np.isnan(elbows[side][0]) == nan
        assert elbows[f"{side}_confidence"][0] == confidence


# ----------------------------------------------------------------------------- malformed copies

BAD_LINE = 10  # 1-based line that each mutation spoils


def _field(index: int, value: str) -> Callable[[list[str]], list[str]]:
    def mutate(fields: list[str]) -> list[str]:
        fields[index] = value
        return fields
    return mutate


MUTATIONS: dict[str, Callable[[list[str]], list[str]]] = {
    "field missing": lambda f: f[:50] + f[51:],
    "extra field": lambda f: [*f[:-1], "0.5", ""],
    "no fields": lambda f: [""],
    "non-numeric x": _field(5, "abc"),
    "nan y": _field(6, "nan"),
    "inf z": _field(7, "inf"),
    "overflow z": _field(7, "1e999"),
    "hex x": _field(21, "0x10"),
    "underscore x": _field(21, "1_0"),
    "empty x": _field(21, ""),
    "blank around x": _field(21, " 0.5"),
    "state 3": _field(8, "3"),
    "state -1": _field(4, "-1"),
    "state 2.0": _field(100, "2.0"),
    "state nan": _field(100, "nan"),
    "timestamp text": _field(0, "t0"),
    "timestamp float": _field(0, "3.5e10"),
    "timestamp negative": _field(0, "-1"),
    "timestamp too long": _field(0, "9" * 19),
}


def _mutated(source: Path, tmp_path: Path, mutate) -> tuple[Path, list[str]]:
    lines = source.read_text().splitlines()
    fields = lines[BAD_LINE - 1].split(",")
    lines[BAD_LINE - 1] = ",".join(mutate(fields))
    target = tmp_path / source.name
    target.write_text("\n".join(lines) + "\n")
    return target, lines


def _check_error(target: Path, line: int | None, original: KinectRecording) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info:
        read_kinect_csv(target)
    err = info.value
    assert err.line == line and err.path == str(target)
    assert f"{target}:{line}" in str(err) if line else str(target) in str(err)
    if line is not None:
        partial = err.partial
        assert isinstance(partial, KinectRecording) and len(partial) == line - 1
        np.testing.assert_array_equal(partial.positions, original.positions[:line - 1])
        np.testing.assert_array_equal(partial.states, original.states[:line - 1])
        np.testing.assert_array_equal(partial.time, original.time[:line - 1])
    return err


@pytest.mark.parametrize("name", sorted(MUTATIONS))
def test_malformed_line_names_file_and_line(joints_12s, tmp_path, name):
    target, _ = _mutated(joints_12s, tmp_path, MUTATIONS[name])
    _check_error(target, BAD_LINE, read_kinect_csv(joints_12s))


@pytest.mark.parametrize("offset", [0, -1, -330_000, 6_000_000_001, 10**17])
def test_non_increasing_timestamp(joints_12s, tmp_path, offset):
    lines = joints_12s.read_text().splitlines()
    previous = int(lines[BAD_LINE - 2].split(",")[0])
    target, _ = _mutated(joints_12s, tmp_path, _field(0, str(previous + offset)))
    err = _check_error(target, BAD_LINE, read_kinect_csv(joints_12s))
    assert "timestamp" in err.reason


def test_first_bad_line_wins(joints_12s, tmp_path):
    """A later overflow must not hide an earlier backwards timestamp, nor the other way round."""
    lines = joints_12s.read_text().splitlines()
    lines[20] = ",".join(_field(1, "1e999")(lines[20].split(",")))  # line 21: x overflows
    lines[30] = ",".join(_field(0, "1")(lines[30].split(",")))  # line 31: time goes back
    target = tmp_path / "two.csv"
    target.write_text("\n".join(lines) + "\n")
    _check_error(target, 21, read_kinect_csv(joints_12s))
    lines[10] = ",".join(_field(0, "1")(lines[10].split(",")))  # line 11: time goes back
    target.write_text("\n".join(lines) + "\n")
    _check_error(target, 11, read_kinect_csv(joints_12s))


def test_blank_line_inside_and_non_utf8(joints_12s, tmp_path):
    original = read_kinect_csv(joints_12s)
    lines = joints_12s.read_bytes().split(b"\n")
    target = tmp_path / "bad.csv"
    target.write_bytes(b"\n".join([*lines[:4], b"", *lines[4:]]))
    _check_error(target, 5, original)
    target.write_bytes(b"\n".join([*lines[:6], lines[6].replace(b"0.", b"0\xff", 1), *lines[7:]]))
    _check_error(target, 7, original)


def test_empty_file(tmp_path):
    target = tmp_path / "empty.csv"
    target.write_text("\n\n")
    _check_error(target, None, None)  # type: ignore[arg-type]


def test_line_endings_and_trailing_comma_are_not_errors(joints_12s):
    """CRLF, no final newline and no trailing comma carry the same data."""
    text = joints_12s.read_text()
    original = parse_kinect_csv(text)
    variants = [text.replace("\n", "\r\n"), text.rstrip("\n"), text.replace(",\n", "\n")]
    for variant in variants:
        rec = parse_kinect_csv(variant)
        np.testing.assert_array_equal(rec.positions, original.positions)
        np.testing.assert_array_equal(rec.states, original.states)
        np.testing.assert_array_equal(rec.time, original.time)
