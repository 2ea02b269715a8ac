"""Mutated real ASF/AMC files: a clean MocapFormatError or a correct parse, never a crash or a hang.

The AMC reader has a vectorised fast path and a line-by-line slow path; on every input the fast
path must either decline (return None) or give exactly what the slow path gives, so it never accepts
what the careful parser rejects. FUZZ_EXAMPLES=5000 in the environment runs a longer search.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
from collections.abc import Iterator
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapfilter.skeleton import amc
from mocapfilter.skeleton.amc import AmcMotion, format_amc, parse_amc, read_amc, write_amc
from mocapfilter.skeleton.asf import AsfSkeleton, parse_asf, read_asf
from mocapfilter.skeleton.errors import MocapFormatError
from tests.conftest import CMU, need

SUBJECTS = ("07", "09", "35", "49", "79")
GARBAGE = ("abc", "nan", "inf", "", "1e999", "0x10", "1_0", "--1")
UNKNOWN_BONES = ("nosuchbone", "LRADIUS", "lradius2", "r", "1", "#x", ":DEGREES")
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "150"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
_FRAME_LINE = re.compile(r"\d+\s*")


# ------------------------------------------------------------------------------------ helpers

@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Fail instead of hanging (SIGALRM, so only where the platform has it)."""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum, frame):
        raise TimeoutError(f"parser still running after {seconds} s (a hang?)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _never_fast(body, expected):
    return None


def parse_slow(text: str, skeleton: AsfSkeleton | None) -> AmcMotion:
    """parse_amc with the vectorised path switched off: the reference result."""
    with mock.patch.object(amc, "_parse_body_fast", _never_fast):
        return parse_amc(text, skeleton, "fuzz.amc")


def parse_spied(text: str, skeleton: AsfSkeleton | None) -> tuple[AmcMotion, bool]:
    """parse_amc as shipped, and whether the fast path took it."""
    real = amc._parse_body_fast
    took: list[bool] = []

    def spy(body, expected):
        result = real(body, expected)
        took.append(result is not None)
        return result

    with mock.patch.object(amc, "_parse_body_fast", spy):
        motion = parse_amc(text, skeleton, "fuzz.amc")
    return motion, took == [True]


def assert_same_motion(a: AmcMotion, b: AmcMotion, ordered: bool = True) -> None:
    """Same frames, channels (in the same order unless not ``ordered``), unit and header."""
    np.testing.assert_array_equal(a.frames, b.frames)
    assert a.frames.dtype == b.frames.dtype == np.int64
    assert list(a.channels) == list(b.channels) if ordered else set(a.channels) == set(b.channels)
    for name in a.channels:
        assert a.channels[name].shape == b.channels[name].shape, name
        np.testing.assert_array_equal(a.channels[name], b.channels[name], err_msg=name)
    assert (a.angle_unit, a.fully_specified, a.comments) == (b.angle_unit, b.fully_specified,
                                                              b.comments)


def check_error(err: MocapFormatError, text: str, path: str) -> None:
    """A clean error: names the file, and a line of the input (or none for the file as a whole)."""
    assert err.path == path and str(err).startswith(path)
    if err.line is not None:
        assert 1 <= err.line <= text.count("\n") + 1
        assert str(err).startswith(f"{path}:{err.line}: ")


def frames_of(text: str) -> tuple[list[str], list[list[str]]]:
    """Split AMC text into header lines and per-frame line lists."""
    header: list[str] = []
    frames: list[list[str]] = []
    for line in text.rstrip("\n").split("\n"):
        if _FRAME_LINE.fullmatch(line):
            frames.append([line])
        elif frames:
            frames[-1].append(line)
        else:
            header.append(line)
    return header, frames


def excerpt(text: str, head: int, tail: int = 0) -> str:
    """The header and the first ``head`` and last ``tail`` frames: still a well-formed AMC file."""
    header, frames = frames_of(text)
    chosen = frames[:head] + (frames[-tail:] if tail else [])
    return "\n".join(header + [line for frame in chosen for line in frame]) + "\n"


# ------------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def asf07() -> str:
    return need(CMU / "07" / "07.asf").read_text()


@pytest.fixture(scope="module")
def skeleton07(asf07) -> AsfSkeleton:
    return parse_asf(asf07)


@pytest.fixture(scope="module")
def amc40() -> str:
    """07_01.amc cut after its 40th frame: big enough for every kind of line, quick to parse."""
    text = excerpt(need(CMU / "07" / "07_01.amc").read_text(), 40)
    assert len(frames_of(text)[1]) == 40
    return text


# ----------------------------------------------------------------------------------- mutations

_TOKEN = re.compile(r"\S+")


@st.composite
def mutated(draw, text: str, bone_lines: bool) -> str:
    """``text`` after one to three random edits of the kinds a damaged file shows.

    ``bone_lines``: bone names are the first word of a line (AMC) rather than after 'name' (ASF).
    """
    assert text.isascii()  # so a character offset is a byte offset
    for _ in range(draw(st.integers(1, 3))):
        lines = text.split("\n")
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["delete", "duplicate", "swap", "truncate", "garbage",
                                     "insert", "rename"]))
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif kind == "truncate":
            text = text[:draw(st.integers(0, len(text)))]
            continue
        elif kind in ("garbage", "insert"):
            spans = [m.span() for m in _TOKEN.finditer(lines[i])] or [(0, 0)]
            start, end = draw(st.sampled_from(spans))
            token = draw(st.sampled_from(GARBAGE)) if kind == "garbage" else draw(
                st.sampled_from([*GARBAGE, "0", "1.5", "-2e3", "root", "lradius", "(1 2)"]))
            if kind == "insert":
                start = end = draw(st.sampled_from([start, end]))
                token = f" {token} "
            lines[i] = lines[i][:start] + token + lines[i][end:]
        else:
            named = [k for k, line in enumerate(lines) if line.split()
                     and (bone_lines or line.split()[0] == "name")
                     and not _FRAME_LINE.fullmatch(line) and line.split()[0][0] not in "#:"]
            k = draw(st.sampled_from(named)) if named else i
            words = list(_TOKEN.finditer(lines[k]))
            if words:
                m = words[0] if bone_lines or len(words) < 2 else words[1]
                lines[k] = lines[k][:m.start()] + draw(st.sampled_from(UNKNOWN_BONES)) + \
                    lines[k][m.end():]
        text = "\n".join(lines)
    return text


def _asf_text() -> str:
    path = CMU / "07" / "07.asf"
    return path.read_text() if path.exists() else "absent"


def _amc_text() -> str:
    path = CMU / "07" / "07_01.amc"
    return excerpt(path.read_text(), 40) if path.exists() else "absent"


# --------------------------------------------------------------------------------- fuzz tests

@FUZZ
@given(text=mutated(_asf_text(), bone_lines=False))
def test_fuzz_asf_clean_error_or_sound_skeleton(asf07, text):
    with time_limit(10):
        try:
            skeleton = parse_asf(text, "fuzz.asf")
        except MocapFormatError as err:
            check_error(err, text, "fuzz.asf")
            return
    assert sorted(skeleton.order()) == sorted(skeleton.bones)
    assert set(skeleton.parents()) == set(skeleton.bones)
    for bone in skeleton.bones.values():
        assert len(bone.limits) == len(bone.dof)
        assert np.all(np.isfinite(bone.direction)) and np.isclose(np.linalg.norm(bone.direction), 1)
        assert np.isfinite(bone.length) and np.all(np.isfinite(bone.axis))
        assert not np.any(np.isnan(bone.limits))
    assert all(np.isfinite(skeleton.root.position)) and all(np.isfinite(skeleton.root.orientation))


@FUZZ
@given(text=mutated(_amc_text(), bone_lines=True), with_skeleton=st.booleans())
def test_fuzz_amc_fast_path_agrees_with_slow_path(skeleton07, text, with_skeleton):
    skeleton = skeleton07 if with_skeleton else None
    with time_limit(10):
        try:
            reference = parse_slow(text, skeleton)
        except MocapFormatError as err:
            check_error(err, text, "fuzz.amc")
            reference = err
        try:
            motion, _ = parse_spied(text, skeleton)
        except MocapFormatError as err:
            assert isinstance(reference, MocapFormatError), "fast path rejected a good file"
            assert str(err) == str(reference)
            return
    assert not isinstance(reference, MocapFormatError), f"fast path accepted: {reference}"
    assert_same_motion(motion, reference)
    for name, values in motion.channels.items():  # every bone row: all numbers, or absent
        finite = np.isfinite(values)
        assert np.all(finite.all(axis=1) | np.isnan(values).all(axis=1)), name
        if skeleton is not None:
            assert values.shape[1] == skeleton.dof_count()[name]
    # What was read is written back losslessly. A bone line without values (possible without a
    # skeleton) cannot be absent from a frame, so on writing it may come first: order may change.
    again = parse_amc(format_amc(motion), skeleton)
    assert_same_motion(motion, again, ordered=False)


def test_fuzz_fixtures_are_the_real_files(asf07, amc40, skeleton07):
    """The strategies read the files at import; make sure they got the real ones."""
    assert _asf_text() == asf07 and _amc_text() == amc40
    motion, fast = parse_spied(amc40, skeleton07)
    assert fast and len(motion) == 40 and len(motion.channels) == 29


# ------------------------------------------------------------------------- every CMU trial

@pytest.mark.parametrize("subject", SUBJECTS)
def test_every_cmu_trial_fast_path_equals_slow_path(cmu, subject):
    """Fast path on each whole file; the slow path (~5x slower) on its first and last 40 frames."""
    skeleton = read_asf(cmu / subject / f"{subject}.asf")
    files = sorted((cmu / subject).glob("*.amc"))
    assert files
    for path in files:
        text = path.read_text()
        motion, fast = parse_spied(text, skeleton)
        assert fast, f"{path.name} went through the slow path"
        n = len(motion)
        rows = np.r_[0:min(40, n), max(40, n - 40):n]
        part = excerpt(text, 40, min(40, max(n - 40, 0)))
        slow = parse_slow(part, skeleton)
        np.testing.assert_array_equal(motion.frames[rows], slow.frames, err_msg=path.name)
        assert list(motion.channels) == list(slow.channels)
        for name, values in motion.channels.items():
            np.testing.assert_array_equal(values[rows], slow.channels[name],
                                          err_msg=f"{path.name} {name}")
        assert_same_motion(parse_spied(part, skeleton)[0], slow)


def test_a_whole_trial_fast_equals_slow(cmu):
    text = (cmu / "07" / "07_01.amc").read_text()
    skeleton = read_asf(cmu / "07" / "07.asf")
    assert_same_motion(parse_spied(text, skeleton)[0], parse_slow(text, skeleton))


# -------------------------------------------------------------------------- malformed examples

def _amc_error(text: str, skeleton: AsfSkeleton | None) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info:
        parse_amc(text, skeleton, "bad.amc")
    check_error(info.value, text, "bad.amc")
    return info.value


def _replace_line(text: str, number: int, new: str) -> str:
    lines = text.split("\n")
    lines[number - 1] = new
    return "\n".join(lines)


# Line 4 of 07_01.amc is frame 1; frame 3 starts at line 64 and its lradius line is 64 + 17.
LRADIUS_3 = 81
FRAME_3 = 64


@pytest.mark.parametrize(("new", "words"), [
    ("lradiusx 47.7", "unknown bone 'lradiusx'"),
    ("lradius 47.7 1.0", "expected 1 value(s)"),
    ("lradius", "expected 1 value(s)"),
    ("lradius abc", "got 'abc'"),
    ("lradius nan", "got 'nan'"),
    ("lradius 1e999", "overflows"),
    ("lradius 0x10", "got '0x10'"),
    ("lradius \u0661\u0662", "expected a number"),  # Arabic-Indic digits: float() takes them
    ("lhumerus 1 2 3", "appears twice"),  # line 80 is lhumerus
])
def test_amc_bad_bone_line(amc40, skeleton07, new, words):
    assert amc40.split("\n")[LRADIUS_3 - 1].startswith("lradius ")
    err = _amc_error(_replace_line(amc40, LRADIUS_3, new), skeleton07)
    assert err.line == LRADIUS_3 and f"bad.amc:{LRADIUS_3}:" in str(err) and words in err.reason
    partial = err.partial
    assert isinstance(partial, AmcMotion) and len(partial) == 3
    np.testing.assert_array_equal(partial.frames, [1, 2, 3])


@pytest.mark.parametrize("frame", ["1e1", "-3", "+3", "3.0", "3.", "0x3", "\u0663"])
def test_amc_frame_line_must_be_digits(amc40, skeleton07, frame):
    """Regression: the fast path read '1e1' as frame 10 where the slow path sees a bone line."""
    text = _replace_line(amc40, FRAME_3, frame)
    err = _amc_error(text, skeleton07)
    assert err.line == FRAME_3 and "unknown bone" in err.reason
    with pytest.raises(MocapFormatError):
        parse_amc(text)  # without a skeleton the next frame's bones then appear twice


@pytest.mark.parametrize("digits", [19, 25, 5000])
def test_amc_huge_frame_number(amc40, skeleton07, digits):
    """Regression: was an OverflowError (int64) or ValueError (int() digit limit)."""
    err = _amc_error(_replace_line(amc40, FRAME_3, "9" * digits), skeleton07)
    assert err.line == FRAME_3 and "too large" in err.reason
    motion = parse_amc(_replace_line(amc40, FRAME_3, "0" * 30 + "3"), skeleton07)
    assert motion.frames[2] == 3


def test_amc_comment_lines_in_the_body_are_skipped():
    """Regression: without a skeleton the fast path read '# 5' lines as a bone named '#'."""
    text = "1\nroot 1 2\n# 5\n2\nroot 3 4\n# 6\n"
    motion, _ = parse_spied(text, None)
    assert list(motion.channels) == ["root"]
    assert_same_motion(motion, parse_slow(text, None))


@pytest.mark.parametrize("cut", ["ltoes ", "ltoes -22.", "lto", "lt"])
def test_amc_truncated_last_line(amc40, skeleton07, cut):
    lines = amc40.rstrip("\n").split("\n")
    assert lines[-1].startswith("ltoes ")
    text = "\n".join([*lines[:-1], cut])
    if cut == "ltoes -22.":  # '-22.' is a complete number: the frame is whole, just rounded
        assert len(parse_amc(text, skeleton07)) == 40
        return
    err = _amc_error(text, skeleton07)
    assert err.line == len(lines) and len(err.partial) == 40  # type: ignore[arg-type]


def test_amc_truncated_in_the_middle_of_a_frame_is_not_an_error(amc40, skeleton07):
    """AMC lets a frame list any subset of bones: a cut after a whole line leaves bones absent."""
    lines = amc40.rstrip("\n").split("\n")
    motion = parse_amc("\n".join(lines[:-5]) + "\n", skeleton07)
    assert np.all(np.isnan(motion.channels["ltoes"][-1]))
    assert np.all(np.isfinite(motion.channels["ltoes"][:-1]))


def _asf_error(text: str) -> MocapFormatError:
    with pytest.raises(MocapFormatError) as info, time_limit(10):
        parse_asf(text, "bad.asf")
    check_error(info.value, text, "bad.asf")
    return info.value


def test_asf_missing_hierarchy(asf07):
    text = asf07[:asf07.index(":hierarchy")]
    err = _asf_error(text)
    assert err.line is None and "missing ':hierarchy'" in err.reason


def test_asf_limits_count_differs_from_dof_count(asf07):
    lines = asf07.split("\n")
    assert lines[24].strip() == "begin" and lines[33].strip() == "(-60.0 70.0)"
    err = _asf_error("\n".join(lines[:33] + lines[34:]))
    assert err.line == 25 and "bad.asf:25:" in str(err) and "3 dof but 2 limits" in err.reason


@pytest.mark.parametrize(("number", "new", "words"), [
    (29, "length abc", "got 'abc'"),
    (29, "length 1e999", "overflows"),
    (28, "direction nan 0 0", "got 'nan'"),
    (28, "direction 0 0", "expected 3 value(s)"),
    (28, "direction 0 0 0", "zero vector"),
    (28, "direction 1e200 1e200 0", "too long"),
    (30, "axis 0 0 20 XYY", "axis of lfemur"),
    (31, "dof rx ry qz", "unknown channel 'qz'"),
    (32, "limits (-160.0 20.0", "expected a limit"),
    (26, "id 2.5", "expected an integer"),
])
def test_asf_bad_bone_field(asf07, number, new, words):
    err = _asf_error(_replace_line(asf07, number, new))
    assert err.line == number and f"bad.asf:{number}:" in str(err) and words in err.reason


def test_asf_root_as_a_child_is_an_error_not_a_hang(asf07):
    """Regression: order() looped forever once 'root' was listed as some bone's child."""
    err = _asf_error(asf07.replace("lhipjoint lfemur", "lhipjoint lfemur root"))
    assert "'root' as its child" in err.reason


def test_asf_unknown_bone_in_hierarchy(asf07):
    err = _asf_error(asf07.replace("lhipjoint lfemur", "lhipjoint lfemurx"))
    assert "unknown bone 'lfemurx'" in err.reason


# ---------------------------------------------------------------------------------- round trip

@pytest.mark.parametrize("subject", SUBJECTS)
def test_write_read_write_is_lossless(cmu, subject, tmp_path):
    skeleton = read_asf(cmu / subject / f"{subject}.asf")
    source = sorted((cmu / subject).glob("*.amc"))[0]
    motion = read_amc(source, skeleton)
    write_amc(motion, tmp_path / "a.amc")
    again = read_amc(tmp_path / "a.amc", skeleton)
    assert_same_motion(motion, again)
    write_amc(again, tmp_path / "b.amc")
    assert (tmp_path / "a.amc").read_bytes() == (tmp_path / "b.amc").read_bytes()


def test_round_trip_with_absent_bones_and_radians(amc40, skeleton07):
    text = amc40.replace(":DEGREES", ":RADIANS")
    lines = text.split("\n")
    text = "\n".join(lines[:LRADIUS_3 - 1] + lines[LRADIUS_3:])  # frame 3 without lradius
    motion = parse_amc(text, skeleton07)
    assert motion.angle_unit == "rad" and np.all(np.isnan(motion.channels["lradius"][2]))
    again = parse_amc(format_amc(motion), skeleton07)
    assert_same_motion(motion, again)
    assert format_amc(again) == format_amc(motion)


def test_read_amc_names_the_file(tmp_path, amc40, skeleton07):
    target = tmp_path / "cut.amc"
    target.write_bytes(_replace_line(amc40, LRADIUS_3, "lradius \xff").encode("latin-1"))
    with pytest.raises(MocapFormatError) as info:
        read_amc(target, skeleton07)
    assert info.value.path == str(target) and "UTF-8" in info.value.reason
    target.write_text(_replace_line(amc40, LRADIUS_3, "lradius x"))
    with pytest.raises(MocapFormatError, match=re.escape(f"{target}:{LRADIUS_3}:")):
        read_amc(target, skeleton07)
