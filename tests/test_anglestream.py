"""The angle-stream CSV: round trip, missing fields, strict errors that keep what was read."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapfilter.skeleton.anglestream import (
    AngleStream,
    format_angle_csv,
    parse_angle_csv,
    read_angle_csv,
    write_angle_csv,
)
from mocapfilter.skeleton.errors import MocapFormatError

angle = st.one_of(st.just(float("nan")), st.floats(-10, 180, allow_nan=False))


@given(st.lists(st.tuples(angle, angle), max_size=50), st.booleans())
def test_write_read_round_trip_is_lossless(rows, with_conf):
    left = np.array([r[0] for r in rows], dtype=float)
    right = np.array([r[1] for r in rows], dtype=float)
    conf = (np.linspace(0, 1, len(rows)), np.ones(len(rows))) if with_conf else (None, None)
    stream = AngleStream.from_angles(left, right, 30.0, *conf)
    again = parse_angle_csv(format_angle_csv(stream))
    np.testing.assert_array_equal(again.left, left)
    np.testing.assert_array_equal(again.right, right)
    np.testing.assert_array_equal(again.frame, np.arange(len(rows)))
    if with_conf:
        np.testing.assert_array_equal(again.left_confidence, conf[0])
    if len(rows) > 1:
        assert again.fps == 30.0


def test_file_round_trip(tmp_path):
    stream = AngleStream.from_angles(np.array([1.5, np.nan]), np.array([np.nan, 2.25]), 60.0)
    write_angle_csv(stream, tmp_path / "a.csv")
    assert (tmp_path / "a.csv").read_text().splitlines()[1:] == ["0,0.0,1.5,", "1,0.016666667,,2.25"]
    assert read_angle_csv(tmp_path / "a.csv").fps == 60.0


@pytest.mark.parametrize("body, line, words", [
    ("frame,time,left\n", 1, "header"),
    ("frame,time,left,right\n0,0,1,2\n1,0.1,x,2\n", 3, "number for left"),
    ("frame,time,left,right\n0,0,1,2\n1,0.1,nan,2\n", 3, "number for left"),
    ("frame,time,left,right\n0,0,1,2\n1,0.1,2\n", 3, "expected 4 fields"),
    ("frame,time,left,right\n0,0,1,2\n0,0.1,2,3\n", 3, "increase"),
    ("frame,time,left,right,left_confidence,right_confidence\n0,0,1,2,1.5,1\n", 2, "[0, 1]"),
])
def test_bad_rows_name_the_file_and_line_and_keep_what_was_read(tmp_path, body, line, words):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(MocapFormatError) as info:
        read_angle_csv(path)
    assert f"bad.csv:{line}:" in str(info.value)
    assert words in str(info.value)
    if line > 2:
        assert len(info.value.partial) == line - 2


@settings(max_examples=200)
@given(st.text(alphabet="0123456789.,-e\nnaxframetiglrh_", max_size=200))
def test_garbage_gives_a_clean_error_or_a_parse(text):
    with contextlib.suppress(MocapFormatError):
        parse_angle_csv("frame,time,left,right\n" + text)
