"""The angle-stream CSV: round trip, missing fields, strict errors that keep what was read."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mocapfilter.skeleton.anglestream import (
    COLUMNS,
    CONFIDENCE_COLUMNS,
    HEADERS,
    AngleStream,
    format_angle_csv,
    parse_angle_bytes,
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


def old_format(stream: AngleStream) -> str:
    """The writer as it was before the vectorised one (its output is the format's definition)."""
    def fmt(x: float) -> str:
        return "" if np.isnan(x) else repr(float(x))

    header = COLUMNS + (CONFIDENCE_COLUMNS if stream.has_confidence else ())
    rows = [",".join(header)]
    cols = [stream.frame.tolist(), [round(t, 9) for t in stream.time.tolist()],
            stream.left.tolist(), stream.right.tolist()]
    if stream.has_confidence:
        cols += [stream.left_confidence.tolist(), stream.right_confidence.tolist()]
    for row in zip(*cols, strict=True):
        rows.append(",".join([str(row[0]), *(fmt(v) for v in row[1:])]))
    return "\n".join(rows) + "\n"


@settings(max_examples=100)
@given(st.lists(st.tuples(angle, angle, st.floats(0, 1e6)), max_size=40), st.booleans(),
       st.integers(-10**6, 10**6))
def test_the_writer_gives_the_old_writers_bytes(rows, with_conf, start):
    n = len(rows)
    stream = AngleStream(np.arange(n) + start, np.cumsum([r[2] + 1e-3 for r in rows]),
                         np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), 30.0,
                         *((np.linspace(0, 1, n), np.ones(n)) if with_conf else (None, None)))
    assert format_angle_csv(stream) == old_format(stream)


@given(st.lists(st.tuples(angle, angle, st.booleans(), st.booleans()), max_size=30),
       st.booleans(), st.booleans())
def test_filled_columns_round_trip_with_or_without_confidences(rows, with_conf, crlf):
    n = len(rows)
    stream = AngleStream.from_angles(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                                     30.0, *((np.full(n, 0.5), np.ones(n)) if with_conf else
                                             (None, None)))
    stream.left_filled = np.array([r[2] for r in rows], dtype=bool)
    stream.right_filled = np.array([r[3] for r in rows], dtype=bool)
    text = format_angle_csv(stream)
    assert text.splitlines()[0].endswith("left_filled,right_filled")
    again = parse_angle_csv(text.replace("\n", "\r\n") if crlf else text)
    np.testing.assert_array_equal(again.left_filled, stream.left_filled)
    np.testing.assert_array_equal(again.right_filled, stream.right_filled)
    np.testing.assert_array_equal(again.left, stream.left)
    assert again.has_confidence == with_conf
    assert not parse_angle_csv("frame,time,left,right\n0,0,1,2\n").has_filled


def slow_only(text: str) -> AngleStream:
    """The same text read by the line-by-line parser alone (a blank line first defeats the fast
    path, which refuses blank lines, without changing any value)."""
    header, _, body = text.partition("\n")
    return parse_angle_csv(header + "\n\n" + body)


@settings(max_examples=300)
@given(st.text(alphabet="0123456789.,-+eE\r\n", max_size=300), st.sampled_from(HEADERS))
def test_the_fast_path_reads_what_the_slow_path_reads_or_defers_to_it(body, header):
    text = ",".join(header) + "\n" + body
    try:
        fast = parse_angle_csv(text)
    except MocapFormatError as err:
        with pytest.raises(MocapFormatError) as slow_err:
            slow_only(text)
        if err.line is not None and slow_err.value.line is not None:
            assert slow_err.value.line == err.line + (1 if err.line > 1 else 0)
        return
    slow = slow_only(text)
    for name in ("frame", "time", "left", "right"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name))


@pytest.mark.parametrize("rows, line, words", [
    ("0,0,1,2\n1,1000000.5,1,2\n", 3, "time jumps by more than 600 s"),
    ("0,0,1,2\n1,0.033,1,2\n2,0.033,1,2\n", 4, "increase"),
    ("0,0,1,2\n1,0.033,1,2\n2,0.02,1,2\n", 4, "increase"),
    ("0,0,1,2\n10000000000000000000,0.033,1,2\n", 3, "too large"),
    ("0,0,1,2\n" + "9" * 400 + ",0.033,1,2\n", 3, "too large"),
    ("0,0,1,2\n1,0.033,1,2\n1000000000000,0.066,1,2\n", 4, "frame number jumps"),
    ("0,0,1,2\n1,0.033,1,2,\n", 3, "expected 4 fields"),
])
def test_rates_times_and_frame_numbers_are_checked_at_the_edge(tmp_path, rows, line, words):
    path = tmp_path / "bad.csv"
    path.write_text("frame,time,left,right\n" + rows)
    with pytest.raises(MocapFormatError) as info:
        read_angle_csv(path)
    assert f"bad.csv:{line}:" in str(info.value) and words in str(info.value)
    assert len(info.value.partial) == line - 2


@pytest.mark.parametrize("step", [100.0, 1e-4])
def test_a_rate_outside_1_to_1000_fps_is_an_error(tmp_path, step):
    path = tmp_path / "slow.csv"
    path.write_text("frame,time,left,right\n" + "".join(f"{k},{k * step!r},1,2\n" for k in range(5)))
    with pytest.raises(MocapFormatError, match="1-1000 fps"):
        read_angle_csv(path)


@pytest.mark.parametrize("field, value", [("left_filled", "2"), ("left_filled", ""),
                                          ("right_filled", "1.0"), ("left_filled", "x")])
def test_filled_flags_are_0_or_1(field, value):
    row = {"left_filled": "0", "right_filled": "1"}
    row[field] = value
    text = f"frame,time,left,right,left_filled,right_filled\n0,0,1,2,{row['left_filled']},"
    with pytest.raises(MocapFormatError, match=f"{field} must be 0 or 1"):
        parse_angle_csv(text + row["right_filled"] + "\n")


def test_random_truncations_and_bit_flips_give_a_clean_error_or_a_parse():
    rng = np.random.default_rng(0)
    left = rng.uniform(0, 150, 200)
    left[rng.random(200) < 0.1] = np.nan
    stream = AngleStream.from_angles(left, rng.uniform(0, 150, 200), 30.0,
                                     rng.uniform(0, 1, 200), rng.uniform(0, 1, 200))
    stream.left_filled, stream.right_filled = np.isnan(left), np.zeros(200, bool)
    data = format_angle_csv(stream).encode()
    for _ in range(300):
        cut = data[: rng.integers(0, len(data))]
        flipped = bytearray(data)
        at = rng.integers(0, len(data))
        flipped[at] ^= 1 << rng.integers(0, 8)
        for sample in (cut, bytes(flipped)):
            with contextlib.suppress(MocapFormatError):
                got = parse_angle_bytes(sample)
                assert len(got) <= 200 and np.all(np.diff(got.frame) > 0)


def test_a_big_file_reads_in_blocks_like_a_small_one(tmp_path):
    n = 200_000  # several blocks of the reader and the writer
    rng = np.random.default_rng(3)
    left = rng.normal(60, 20, n)
    left[rng.random(n) < 0.05] = np.nan
    stream = AngleStream.from_angles(left, rng.normal(60, 20, n), 120.0)
    write_angle_csv(stream, tmp_path / "big.csv")
    assert (tmp_path / "big.csv").read_text() == old_format(stream)
    again = read_angle_csv(tmp_path / "big.csv")
    np.testing.assert_array_equal(again.left, left)
    assert again.fps == 120.0
    lines = (tmp_path / "big.csv").read_text().split("\n")
    lines[150_001] = lines[150_001].replace(",", ",,", 1)
    (tmp_path / "bad.csv").write_text("\n".join(lines))
    with pytest.raises(MocapFormatError) as info:
        read_angle_csv(tmp_path / "bad.csv")
    assert info.value.line == 150_002 and len(info.value.partial) == 150_000


@given(st.lists(st.floats(allow_nan=True, allow_infinity=False), max_size=50))
@example([1e16, -1e300, 1e-05, 123.5])  # orjson 3.9 writes 1e16 where repr writes 1e+16
def test_values_are_written_as_repr_writes_them(values):
    from mocapfilter.skeleton.anglestream import _tokens

    expected = [b"" if np.isnan(v) else repr(v).encode() for v in values]
    assert _tokens(np.array(values, dtype=float)) == expected


@given(st.lists(st.one_of(st.floats(-1e7, 1e7), st.integers(-10**15, 10**15).map(lambda k: k / 2e9),
                          st.integers(0, 10**12).map(lambda k: (k + 0.5) / 1e9)), max_size=50))
def test_times_are_rounded_to_the_ns_as_python_rounds(times):
    from mocapfilter.skeleton.anglestream import round_ns

    got = round_ns(np.array(times, dtype=float)).tolist()
    assert got == [round(t, 9) for t in times]
