"""``mocapfilter clean``: the input's own frames out, filled values marked, AMC/BVH text untouched
but for the elbow values, bad input refused or rejected and counted."""

from __future__ import annotations

import numpy as np
import pytest

from mocapfilter.daemon.cli import main
from mocapfilter.models.cleanfile import (
    CLEAN_MODEL,
    clean30,
    clean_file,
    clean_native,
    clean_phases,
    clean_stream,
    phases,
)
from mocapfilter.models.inference import load_model
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.models.noise import measured_levels
from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.anglestream import AngleStream, read_angle_csv, write_angle_csv
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.bvh import elbows_from_bvh, find_arm, format_bvh, read_bvh
from mocapfilter.skeleton.convert import amc_to_bvh
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import resample
from mocapfilter.skeleton.sources import native_stream


@pytest.fixture(scope="module")
def shipped():
    return load_model("default")


@pytest.fixture(scope="module")
def offline():
    """The whole-take model `clean` runs by default (CLEAN_MODEL)."""
    return load_model(CLEAN_MODEL)


@pytest.fixture(scope="module", params=["default", "offline"])
def either(request):
    """Each shipped model `clean` can run: the live default (``--model default``, ``--live``) and
    the whole-take offline model (the default of `clean`)."""
    return load_model(request.param)


class Identity:
    """The smallest model of the ``.clean(raw30)`` interface: it changes nothing, so whatever a
    file gains or loses on the way is the rate handling's own doing."""

    name = "identity"

    def clean(self, raw: np.ndarray) -> np.ndarray:
        return np.asarray(raw, dtype=float)


class Unknowable:
    """A model that can estimate nothing for the left arm (NaN), and keeps the right."""

    name = "unknowable"

    def clean(self, raw: np.ndarray) -> np.ndarray:
        out = np.asarray(raw, dtype=float).copy()
        out[:, 0] = np.nan
        return out


def roughness(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.diff(x, 2) ** 2)))


def cmu_angles(cmu, trial: str) -> AngleStream:
    return native_stream(cmu / trial.split("_")[0] / f"{trial}.amc")


# ------------------------------------------------------------------------------ rates and rows


@pytest.mark.parametrize("n", [0, 1, 5, 19, 20, 21, 100])
def test_csv_of_any_length_and_with_a_whole_arm_missing(model, tmp_path, n):
    left = np.linspace(10, 60, n)
    right = np.full(n, np.nan)
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_angle_csv(AngleStream.from_angles(left, right, 30.0), src)
    report = clean_file(model, src, dst)
    again = read_angle_csv(dst)
    assert len(again) == n and np.all(np.isfinite(again.left)) and np.all(np.isfinite(again.right))
    np.testing.assert_array_equal(again.left, report.cleaned.left)
    np.testing.assert_allclose(again.left, model.clean(np.column_stack([left, right]))[:, 0],
                               atol=KERNEL_TOLERANCE, rtol=0)
    np.testing.assert_array_equal(again.left_filled, np.zeros(n, bool))
    np.testing.assert_array_equal(again.right_filled, np.ones(n, bool))
    assert report.filled == {"left": 0, "right": n} and report.still_missing["right"] == 0


def test_the_streaming_blocks_equal_the_whole_take(shipped, cmu):
    """To float32 rounding: the kernel's blocks differ in size (models/kernel.py)."""
    take = cmu_angles(cmu, "79_01")
    raw = np.tile(resample(np.column_stack([take.left, take.right]), take.fps), (30, 1))
    raw[np.random.default_rng(0).random(raw.shape) < 0.2] = np.nan
    raw[500:900, 1] = np.nan
    assert len(raw) > 2 * 4096
    out, replaced = clean30(shipped, raw)
    np.testing.assert_allclose(out, shipped.clean(raw), atol=KERNEL_TOLERANCE, rtol=0)
    # replaced: the seen samples the live model's despiking rejects (made up, marked filled)
    stream, _ = measured_levels(raw, True)
    np.testing.assert_array_equal(replaced, np.isnan(stream) & np.isfinite(raw))
    assert replaced.any()  # a few, at the seams of the tiles


@pytest.mark.parametrize("fps", [15.0, 25.0, 30.0, 60.0, 120.0])
def test_csv_keeps_its_rows_frame_numbers_and_times_at_any_rate(either, cmu, tmp_path, fps):
    take = cmu_angles(cmu, "07_01")  # 120 fps
    step = 120.0 / fps
    pick = np.unique(np.round(np.arange(0, len(take), step)).astype(int))
    frame = np.arange(len(pick)) + 7
    frame[40:] += 3  # three dropped frames
    rng = np.random.default_rng(1)
    jitter = 0.0 if fps == 30.0 else 0.2  # irregular times, but for a regular 30-fps file
    time = 0.25 + frame / fps + rng.uniform(-jitter, jitter, len(frame)) / fps
    stream = AngleStream(frame, time, take.left[pick], take.right[pick], fps)
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_angle_csv(stream, src)
    clean_file(either, src, dst)
    out, back = read_angle_csv(dst), read_angle_csv(src)
    assert np.isfinite(out.left).all() and np.isfinite(out.right).all()
    np.testing.assert_array_equal(out.frame, back.frame)
    np.testing.assert_array_equal(out.time, back.time)
    assert out.fps == back.fps
    if fps == 30.0:  # on the grid: the model's own values (what the daemon publishes)
        grid = np.full((frame[-1] - frame[0] + 1, 2), np.nan)
        grid[frame - frame[0]] = np.column_stack([back.left, back.right])
        expected = either.clean(grid)[frame - frame[0]]
        np.testing.assert_allclose(np.column_stack([out.left, out.right]), expected,
                                   atol=KERNEL_TOLERANCE, rtol=0)


@pytest.mark.parametrize("fps", [15.0, 24.0, 29.97, 30.0, 50.0, 60.0, 100.0, 120.0, 240.0])
def test_a_model_that_changes_nothing_gives_the_input_back_exactly(fps):
    rng = np.random.default_rng(2)
    values = 40 + 30 * np.sin(np.arange(997)[:, None] / fps * np.array([5.0, 7.0]))
    values += rng.normal(0, 1, values.shape)
    np.testing.assert_array_equal(clean_native(Identity(), values, fps)[0], values)
    np.testing.assert_array_equal(clean_phases(Identity(), values, fps, 1)[0], values)


def test_phases_cover_each_rate_with_streams_of_about_30_fps():
    assert [phases(f) for f in (1, 15, 30, 44, 45, 60, 119, 120, 1000)] == [1, 1, 1, 1, 2, 2, 4, 4,
                                                                            33]


@pytest.mark.parametrize("trial", ["07_01", "35_01", "49_18", "09_06"])
def test_clean_120_fps_cmu_takes_change_no_more_than_the_model_does_and_no_rougher(
        either, cmu, tmp_path, trial):
    """What `clean` adds to the model's own change at 30 fps is little: the change on a clean
    120-fps take is within 5 % of the model's change on the take's 30-fps decimation, the last
    frames are not held (before: up to 7 deg on the last frame), and the roughness does not rise
    (on 09_06 the phases alone would raise it 1.075x: its right arm takes the 30-fps correction).
    Within 5 % or 0.025 deg: the offline model's four phases of 07_01 change it 0.083 deg where
    its 30-fps decimation changes 0.072; the live default's 0.151 where its decimation changes
    0.129 (since its seen samples are the Kalman smoother's; 0.300 and 0.285 before)."""
    src = cmu / trial.split("_")[0] / f"{trial}.amc"
    out = tmp_path / "out.amc"
    report = clean_file(either, src, out)
    take = native_stream(src)
    raw = np.column_stack([take.left, take.right])
    cleaned = np.column_stack([report.cleaned.left, report.cleaned.right])
    change = np.sqrt(np.mean((cleaned - raw) ** 2))
    r30 = resample(raw, take.fps)
    model_change = np.sqrt(np.mean((either.clean(r30) - r30) ** 2))
    assert change <= max(model_change * 1.05, model_change + 0.025)  # live on 07_01: +0.022
    # The sixth round's live model read the fast motion of a run (09_06) as jitter and left its
    # left elbow 1.0136x as rough as it came in; with the Kalman smoother for seen samples every
    # arm of these takes comes out smoother (0.74-0.92x, docs/model_experiments.md, seventh
    # round), as with the offline model.
    for k in range(2):
        assert roughness(cleaned[:, k]) <= roughness(raw[:, k]) * 1.002
    assert np.abs(cleaned[-4:] - raw[-4:]).max() < 2.0
    again = native_stream(out, asf=src.parent / f"{trial.split('_')[0]}.asf", fps=take.fps)
    np.testing.assert_allclose(again.left, report.cleaned.left, rtol=0, atol=1e-12)


def test_clean_120_fps_cmu_takes_change_less_than_a_tenth_of_a_degree(offline, cmu):
    """Issue 11's target for `clean` (the offline model): on the clean 120-fps CMU takes the RMS
    change is below 0.1 deg (measured 0.099; 0.095 before the live model's estimate was averaged
    in, bench/native_rates.py) and no arm comes out rougher than it went in."""
    sq = n = 0.0
    for path in sorted(cmu.glob("*/*.amc")):
        take = native_stream(path)
        if take.fps != 120.0:
            continue
        raw = np.column_stack([take.left, take.right])
        cleaned = clean_native(offline, raw, take.fps)[0]
        sq, n = sq + float(np.sum((cleaned - raw) ** 2)), n + raw.size
        for k in range(2):
            assert roughness(cleaned[:, k]) <= roughness(raw[:, k]), (path.name, k)
    assert n > 0 and np.sqrt(sq / n) < 0.1


def test_fifteen_fps_csv_from_a_real_take(offline, cmu, tmp_path):
    take = cmu_angles(cmu, "79_01")  # 60 fps
    stream = AngleStream.from_angles(take.left[::4], take.right[::4], 15.0)
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_angle_csv(stream, src)
    assert main(["clean", str(src), "-o", str(dst)]) == 0
    out = read_angle_csv(dst)
    assert len(out) == len(stream) and out.fps == 15.0
    np.testing.assert_array_equal(out.time, read_angle_csv(src).time)
    grid = offline.clean(resample(np.column_stack([stream.left, stream.right]), 15.0))
    np.testing.assert_array_equal(np.column_stack([out.left, out.right]), grid[::2])


# --------------------------------------------------------------------- filled and never made up


def test_filled_and_unfillable_samples_are_marked_and_counted(tmp_path, cmu):
    take = cmu_angles(cmu, "79_01")
    left, right = take.left[::2].copy(), take.right[::2].copy()
    left[50:60] = np.nan
    right[10:15] = np.nan
    src = tmp_path / "in.csv"
    write_angle_csv(AngleStream.from_angles(left, right, 30.0), src)
    report = clean_file(Unknowable(), src, tmp_path / "out.csv")
    out = read_angle_csv(tmp_path / "out.csv")
    np.testing.assert_array_equal(out.left, left)  # where nothing can be estimated: the input
    assert not out.left_filled.any() and report.filled["left"] == 0  # never a made-up value
    assert report.still_missing == {"left": 10, "right": 5} and not out.right_filled.any()
    assert report.missing == {"left": 10, "right": 5}


@pytest.mark.parametrize("fps", [15.0, 30.0, 120.0])
def test_a_spike_the_offline_model_replaces_is_flagged_filled_and_counted(offline, shipped,
                                                                         tmp_path, capsys, fps):
    """At 30 fps and in each 30-fps phase as it is; through the grid (15 fps) at its nearest
    grid frame (there the spike's interpolation also pushes a neighbour out: replaced too)."""
    t = np.arange(int(10 * fps)) / fps
    left, right = 40 + 20 * np.sin(2 * np.pi * t / 1.1), 45 - 20 * np.sin(2 * np.pi * t / 1.1)
    spike = int(3.3 * fps)
    left[spike] += 25.0  # a sensor spike on a seen sample
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_angle_csv(AngleStream.from_angles(left, right, fps), src)
    assert main(["clean", str(src), "-o", str(dst)]) == 0
    out = read_angle_csv(dst)
    flagged = np.flatnonzero(out.left_filled)
    assert spike in flagged and np.abs(flagged - spike).max() <= (1 if fps < 30 else 0)
    assert not out.right_filled.any()
    # its neighbours' estimate; through the grid the spike's interpolated neighbours stay and
    # about half of it remains (13 of 25 deg at 15 fps: docs/offline_model.md, Limitations)
    assert abs(out.left[spike] - (left[spike] - 25.0)) < (15.0 if fps < 30 else 1.5)
    err = capsys.readouterr().err
    assert "replaced" in err and f"left          0        0        0        0 {len(flagged):>8}" in err
    report = clean_file(shipped, src, dst)  # the live model rejects it as a spike too
    assert report.replaced == {"left": 1, "right": 0}
    assert np.flatnonzero(report.cleaned.left_filled).tolist() == [spike]
    assert not report.cleaned.right_filled.any()


def test_amc_and_bvh_keep_the_file_value_where_the_model_has_none(cmu, tmp_path):
    src = cmu / "07" / "07_01.amc"
    clean_file(Unknowable(), src, tmp_path / "out.amc")
    before, after = src.read_text().split("\n"), (tmp_path / "out.amc").read_text().split("\n")
    assert [a for a, b in zip(before, after, strict=True) if a != b] == []  # identity on the right


def test_implausible_samples_are_rejected_counted_and_move_nothing_else(offline, tmp_path, cmu,
                                                                        capsys):
    take = cmu_angles(cmu, "79_01")
    left, right = take.left[::2].copy(), take.right[::2].copy()
    plain, bad, gap = tmp_path / "plain.csv", tmp_path / "bad.csv", tmp_path / "gap.csv"
    write_angle_csv(AngleStream.from_angles(left, right, 30.0), plain)
    text = plain.read_text().split("\n")
    for row, value in ((101, "1e300"), (151, "1000")):  # row k is on line k + 2
        fields = text[row + 1].split(",")
        fields[2] = value
        text[row + 1] = ",".join(fields)
    bad.write_text("\n".join(text))
    holes = left.copy()
    holes[[101, 151]] = np.nan
    write_angle_csv(AngleStream.from_angles(holes, right, 30.0), gap)
    assert main(["clean", str(bad), "-o", str(tmp_path / "a.csv")]) == 0
    assert "left          2        2        2        0" in capsys.readouterr().err
    report_gap = clean_file(offline, gap, tmp_path / "b.csv")
    report_clean = clean_file(offline, plain, tmp_path / "c.csv")
    a, b = read_angle_csv(tmp_path / "a.csv"), read_angle_csv(tmp_path / "b.csv")
    np.testing.assert_array_equal(a.left, b.left)  # a rejected sample is a missing sample
    np.testing.assert_array_equal(a.right, b.right)
    assert a.left_filled[[101, 151]].all()  # and the seen samples the offline model replaced:
    np.testing.assert_array_equal(a.left_filled, b.left_filled)  # the same as in the gap file
    # the other arm moves by the joint model's response to two missing samples (0.14 deg here),
    # not by the 7-20 deg that the values themselves bent it by before
    assert np.abs(report_gap.cleaned.right - report_clean.cleaned.right).max() < 0.25


# ------------------------------------------------------------------ AMC and BVH text untouched


def changed_tokens(before: str, after: str) -> list[tuple[int, int]]:
    """(line, token index) of every whitespace-separated token that differs; the lines must
    correspond one to one and every other character must be identical."""
    a, b = before.split("\n"), after.split("\n")
    assert len(a) == len(b)
    out = []
    for number, (x, y) in enumerate(zip(a, b, strict=True)):
        if x == y:
            continue
        tx, ty = x.split(), y.split()
        assert len(tx) == len(ty)
        diff = [k for k, (p, q) in enumerate(zip(tx, ty, strict=True)) if p != q]
        assert x.endswith("\r") == y.endswith("\r")
        out += [(number, k) for k in diff]
    return out


def exponent(token: str) -> str:
    """A number token in C's %e with a three-digit exponent (``-2.43511e-015``)."""
    try:
        mantissa, power = f"{float(token):.5e}".split("e")
    except ValueError:
        return token
    return f"{mantissa}e{power[0]}{int(power[1:]):03d}"


@pytest.mark.parametrize("variant", ["as is", "crlf", "no final newline", "exponents"])
def test_amc_diff_shows_only_elbow_values(shipped, cmu, tmp_path, variant):
    text = (cmu / "07" / "07_02.amc").read_bytes().decode()
    if variant == "crlf":
        text = text.replace("\n", "\r\n")
    elif variant == "no final newline":
        text = text.rstrip("\n")
    elif variant == "exponents":  # numbers as some exporters write them: -2.43511e-015
        text = "\n".join(" ".join(exponent(t) for t in line.split(" ")) if line[:1].isalpha()
                         else line for line in text.split("\n"))
    src = tmp_path / "07_02.amc"
    src.write_bytes(text.encode())
    out = tmp_path / "out.amc"
    clean_file(shipped, src, out, asf=cmu / "07" / "07.asf", fps=120.0)
    after = out.read_bytes().decode()
    lines = text.split("\n")
    changes = changed_tokens(text, after)
    assert changes and {lines[n].split()[0] for n, _ in changes} == {"lradius", "rradius"}
    assert {k for _, k in changes} == {1}
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(out, skeleton)
    report_values = native_stream(out, asf=cmu / "07" / "07.asf", fps=120.0)
    assert len(motion) == len(read_amc(src, skeleton))
    np.testing.assert_array_equal(report_values.left, motion.channels["lradius"][:, 0])


def bvh_text(cmu, variant: str) -> str:
    skeleton = read_asf(cmu / "07" / "07.asf")
    text = format_bvh(amc_to_bvh(skeleton, read_amc(cmu / "07" / "07_03.amc", skeleton), 120.0))
    if variant == "crlf":
        text = text.replace("\n", "\r\n")
    elif variant == "odd numbers":
        lines = text.split("\n")
        body = lines.index("MOTION") + 3
        for i in range(body, len(lines) - 1):
            lines[i] = "  ".join(f"{float(t):.6e}".replace("e-0", "e-00").replace("e+0", "e+00")
                                 for t in lines[i].split()) + " \t"
        text = "\n".join(lines).rstrip("\n")
    return text


@pytest.mark.parametrize("variant", ["as written", "crlf", "odd numbers"])
def test_bvh_diff_shows_only_elbow_values(shipped, cmu, tmp_path, variant):
    text = bvh_text(cmu, variant)
    src, out = tmp_path / "in.bvh", tmp_path / "out.bvh"
    src.write_bytes(text.encode())
    report = clean_file(shipped, src, out)
    bvh = read_bvh(src)
    lines = text.split("\n")
    start = bvh.frame_lines[0]
    elbow_columns = set()
    for side in ("left", "right"):
        cols = bvh.channel_index(find_arm(bvh, side)[1])
        elbow_columns |= set(range(cols.start, cols.stop))
    changes = changed_tokens(text, out.read_bytes().decode())
    assert changes and all(n >= start for n, _ in changes)
    assert {k for _, k in changes} <= elbow_columns
    elbows = elbows_from_bvh(read_bvh(out))
    np.testing.assert_allclose(elbows["left"], report.cleaned.left, atol=1e-6)
    np.testing.assert_allclose(elbows["right"], report.cleaned.right, atol=1e-6)
    assert text.endswith("\n") == out.read_bytes().decode().endswith("\n")
    assert len(lines) == len(out.read_bytes().decode().split("\n"))


# --------------------------------------------------------------------------- errors and names


def test_output_of_another_format_is_an_error(tmp_path, capsys):
    src = tmp_path / "in.csv"
    write_angle_csv(AngleStream.from_angles(np.arange(40.0), np.arange(40.0), 30.0), src)
    assert main(["clean", str(src), "-o", str(tmp_path / "y.bvh")]) == 1
    err = capsys.readouterr().err
    assert "y.bvh" in err and "must end in .csv" in err and "Traceback" not in err
    assert not (tmp_path / "y.bvh").exists()


@pytest.mark.parametrize("fps", ["0.001", "-30", "nan", "inf", "1e9"])
def test_bad_rate_flags_are_errors_naming_the_flag(cmu, tmp_path, capsys, fps):
    src = cmu / "07" / "07_01.amc"
    assert main(["clean", str(src), "-o", str(tmp_path / "o.amc"), f"--fps={fps}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fps" in err[0] and "1-1000 fps" in err[0]


def renamed_bvh(cmu, rename) -> str:
    skeleton = read_asf(cmu / "07" / "07.asf")
    bvh = amc_to_bvh(skeleton, read_amc(cmu / "07" / "07_01.amc", skeleton), 120.0)
    text = format_bvh(bvh)
    for old, new in rename.items():
        text = text.replace(f"JOINT {old}\n", f"JOINT {new}\n")
    return text


CMU_ARM = {"lhumerus": "{}Arm", "lradius": "{}ForeArm", "lwrist": "{}Hand"}


@pytest.mark.parametrize("pattern", ["Character1_Left{}", "mixamorig_Left{}", "mixamorig:Left{}",
                                     "Kinect"])
def test_bvh_arms_under_prefixes_and_kinect_names_are_found(cmu, tmp_path, pattern):
    if pattern == "Kinect":
        rename = {"lhumerus": "ShoulderLeft", "lradius": "ElbowLeft", "lwrist": "WristLeft",
                  "rhumerus": "ShoulderRight", "rradius": "ElbowRight", "rwrist": "WristRight"}
    else:
        rename = {}
        for side, word in (("l", "Left"), ("r", "Right")):
            for bone, part in (("humerus", "Arm"), ("radius", "ForeArm"), ("wrist", "Hand")):
                rename[f"{side}{bone}"] = pattern.replace("Left", word).format(part)
    src = tmp_path / "named.bvh"
    src.write_text(renamed_bvh(cmu, rename))
    expected = native_stream(cmu / "07" / "07_01.amc")
    got = native_stream(src)
    np.testing.assert_allclose(got.left, expected.left, atol=1e-6)
    np.testing.assert_allclose(got.right, expected.right, atol=1e-6)


def test_bvh_without_known_arm_names_is_an_error_listing_its_joints_or_takes_arms(
        cmu, tmp_path, capsys):
    rename = {"lhumerus": "A1", "lradius": "A2", "lwrist": "A3",
              "rhumerus": "B1", "rradius": "B2", "rwrist": "B3"}
    src = tmp_path / "odd.bvh"
    src.write_text(renamed_bvh(cmu, rename))
    out = tmp_path / "out.bvh"
    assert main(["clean", str(src), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "no arm" in err and "A2" in err and "B3" in err and "--arms" in err
    assert not out.exists()
    assert main(["clean", str(src), "-o", str(out), "--arms", "A1,A2,A3:B1,B2,B3"]) == 0
    expected = native_stream(cmu / "07" / "07_01.amc")
    got = native_stream(out, arms={"left": ("A1", "A2", "A3"), "right": ("B1", "B2", "B3")})
    assert np.abs(got.left - expected.left).max() > 0  # cleaned
    assert main(["clean", str(src), "-o", str(out), "--arms", "A1,A2,Nope:"]) == 1
    assert "'Nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["clean", str(src), "-o", str(out), "--arms", "A1,A2"])
    with pytest.raises(MocapFormatError, match="no arm"):
        native_stream(src)


def test_clean_command_runs_the_offline_model_unless_told_otherwise(offline, shipped, tmp_path,
                                                                   capsys):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    left = 30 + 20 * np.sin(np.arange(90) / 5)
    left[30:45] = np.nan
    write_angle_csv(AngleStream.from_angles(left, left + 5, 30.0), src)
    raw = np.column_stack([left, left + 5])
    for flags, model in (([], offline), (["--model", "default"], shipped)):
        assert main(["clean", str(src), "-o", str(dst), *flags]) == 0
        out = read_angle_csv(dst)
        np.testing.assert_allclose(np.column_stack([out.left, out.right]), model.clean(raw),
                                   atol=KERNEL_TOLERANCE, rtol=0)  # the live model: its blocks
        assert np.all(np.isfinite(out.left)) and out.left_filled.sum() == 15
        err = capsys.readouterr().err
        assert f"(model {model.name})" in err and "left         15        0       15        0" in err


def test_an_arm_never_seen_stays_empty_and_counted_unless_the_other_arm_walks(offline, cmu,
                                                                              tmp_path, capsys):
    """The offline model makes up no constant for an arm it cannot estimate: beside everyday
    motion (79_01) it stays empty, unflagged and counted as unfilled; beside a walk (07_01, the
    other arm half a cycle away) it is filled, flagged and counted."""
    for trial, fills in (("79_01", False), ("07_01", True)):
        take = cmu_angles(cmu, trial)
        arms = resample(np.column_stack([take.left, take.right]), take.fps)
        n = len(arms)
        src, dst = tmp_path / f"{trial}.csv", tmp_path / f"{trial}-out.csv"
        write_angle_csv(AngleStream.from_angles(arms[:, 0], np.full(n, np.nan), 30.0), src)
        assert main(["clean", str(src), "-o", str(dst)]) == 0
        out = read_angle_csv(dst)
        err = capsys.readouterr().err
        assert np.isfinite(out.left).all()  # flagged only where replaced as an outlier:
        replaced = offline.clean_marked(np.column_stack([arms[:, 0], np.full(n, np.nan)]))[1]
        np.testing.assert_array_equal(out.left_filled, replaced[:, 0])
        if fills:
            assert np.isfinite(out.right).all() and out.right_filled.all()
            assert f"right  {n:>8}        0 {n:>8}        0" in err
        else:
            assert np.isnan(out.right).all() and not out.right_filled.any()
            assert f"right  {n:>8}        0        0 {n:>8}" in err
            assert ",," in dst.read_text().split("\n")[5]  # empty in the file, not 0 or a mean


def test_clean_live_is_the_daemons_model(tmp_path, capsys):
    src = tmp_path / "in.csv"
    write_angle_csv(AngleStream.from_angles(np.linspace(10, 90, 60), np.full(60, 40.0), 30.0), src)
    config = tmp_path / "c.toml"
    config.write_text('[filter]\nmodel = "paper"\n')
    assert main(["--config", str(config), "clean", str(src), "-o", str(tmp_path / "o.csv"),
                 "--live"]) == 0
    assert "(model paper)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["clean", str(src), "-o", str(tmp_path / "o.csv"), "--live", "--model", "paper"])


def test_clean_command_reports_bad_input_and_unknown_models(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,time,left,right\n0,0,1,2\n1,0.03,abc,2\n")
    assert main(["clean", str(bad), "-o", str(tmp_path / "o.csv")]) == 1
    assert "bad.csv:3" in capsys.readouterr().err
    good = tmp_path / "good.csv"
    good.write_text("frame,time,left,right\n0,0,1,2\n")
    assert main(["clean", str(good), "-o", str(tmp_path / "o.csv"), "--model", "nope"]) == 1
    assert "no model 'nope'" in capsys.readouterr().err


def test_stream_level_cleaning_of_an_empty_stream(model):
    out, rejected = clean_stream(model, AngleStream.from_angles(np.zeros(0), np.zeros(0), 30.0))
    assert len(out) == 0 and rejected == {"left": 0, "right": 0}


def test_clean_live_of_a_30_fps_csv_is_what_the_daemon_publishes_bit_for_bit(cmu, tmp_path):
    import zmq

    from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT
    from tests.daemonkit import Collector, Running, config_for

    take = cmu_angles(cmu, "79_01")
    left, right = take.left[::2].copy(), take.right[::2].copy()  # 60 -> 30 fps
    left[100:130] = np.nan
    right[200:204] = np.nan
    src = tmp_path / "take.csv"
    write_angle_csv(AngleStream.from_angles(left, right, 30.0), src)
    assert main(["clean", str(src), "-o", str(tmp_path / "live.csv"), "--live"]) == 0
    live = read_angle_csv(tmp_path / "live.csv")
    config = config_for(src, daemon={"wait_for_subscribers": 1})
    context = zmq.Context()
    try:
        with Running(config, load_model(config["filter"]["model"])) as daemon:
            sub = Collector(context, daemon.pub_endpoint)  # the replay starts once it is there
            assert sub.wait_for(lambda c: len(c.of(TOPIC_CLEAN)) == len(left)
                                and any(p["event"] == "source.ended" for p in c.of(TOPIC_EVENT)))
            sub.close()
    finally:
        context.destroy(linger=0)
    clean = sub.of(TOPIC_CLEAN)
    published = np.array([[p["left"]["angle"], p["right"]["angle"]] for p in clean], dtype=float)
    np.testing.assert_array_equal(np.column_stack([live.left, live.right]), published)
    filled = np.array([[p["left"]["filled"], p["right"]["filled"]] for p in clean])
    np.testing.assert_array_equal(np.column_stack([live.left_filled, live.right_filled]), filled)


def test_many_files_into_a_folder_go_on_past_a_bad_one_and_exit_non_zero(cmu, tmp_path, capsys):
    skeleton = read_asf(cmu / "07" / "07.asf")
    inputs = tmp_path / "in"
    inputs.mkdir()
    for trial in ("07_01", "07_02"):
        bvh = amc_to_bvh(skeleton, read_amc(cmu / "07" / f"{trial}.amc", skeleton), 120.0)
        (inputs / f"{trial}.bvh").write_text(format_bvh(bvh))
    (inputs / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    write_angle_csv(AngleStream.from_angles(np.linspace(0, 90, 50), np.full(50, 30.0), 30.0),
                    inputs / "take.csv")
    out = tmp_path / "out"
    assert main(["clean", str(inputs), "-o", str(out) + "/"]) == 1
    err = capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["07_01.bvh", "07_02.bvh", "take.csv"]
    assert "broken.bvh" in err and "FAILED" in err and "1 of 4 files failed" in err
    assert "\r" not in err  # no progress bar when stderr is not a terminal
    for trial in ("07_01", "07_02"):
        assert changed_tokens((inputs / f"{trial}.bvh").read_text(),
                              (out / f"{trial}.bvh").read_text())
    assert main(["clean", str(inputs / "07_01.bvh"), str(inputs / "take.csv"), "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().err
    assert main(["clean", str(inputs / "take.csv"), str(inputs / "take.csv"), "-o", str(out)]) == 1
    assert "would both be written" in capsys.readouterr().err
    assert main(["clean", str(inputs / "take.csv"), "-o", str(inputs) + "/"]) == 1
    assert "overwrite its input" in capsys.readouterr().err


def test_many_files_show_one_progress_bar_on_a_terminal(tmp_path):
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios

    for name in ("a.csv", "b.csv"):
        write_angle_csv(AngleStream.from_angles(np.linspace(0, 90, 40), np.full(40, 30.0), 30.0),
                        tmp_path / name)
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # a real size
    proc = subprocess.run([sys.executable, "-m", "mocapfilter.daemon.cli", "clean",
                           str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "-o",
                           str(tmp_path / "out")], stderr=slave, stdout=subprocess.DEVNULL,
                          timeout=120, check=False)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    assert proc.returncode == 0
    assert b"\r" in seen and b"2/2" in seen and b"clean (model offline)" in seen


@pytest.mark.parametrize("kind", ["amc", "bvh"])
def test_random_truncations_and_bit_flips_clean_or_fail_cleanly(model, cmu, tmp_path, kind):
    """Damaged real files through `clean`: a written copy that differs only in elbow values, or a
    MocapFormatError naming the file; never another exception."""
    skeleton = read_asf(cmu / "07" / "07.asf")
    if kind == "amc":
        text = (cmu / "07" / "07_01.amc").read_bytes()
        text = b"\n".join(text.split(b"\n")[: 3 + 30 * 40])  # the header and 40 frames
    else:
        bvh = amc_to_bvh(skeleton, read_amc(cmu / "07" / "07_01.amc", skeleton), 120.0)
        lines = format_bvh(bvh).split("\n")
        body = lines.index("MOTION") + 3
        text = "\n".join(lines[:body - 3] + ["MOTION", "Frames: 40", lines[body - 1]]
                         + lines[body:body + 40]).encode() + b"\n"
    rng = np.random.default_rng(5)
    src, out = tmp_path / f"t.{kind}", tmp_path / f"o.{kind}"
    outcomes = {"written": 0, "refused": 0}
    for trial in range(60):
        data = bytearray(text[: rng.integers(1, len(text))] if trial % 2 else text)
        for _ in range(rng.integers(0, 3) if trial % 2 else rng.integers(1, 4)):
            at = int(rng.integers(0, len(data)))
            data[at] ^= 1 << int(rng.integers(0, 8))
        src.write_bytes(bytes(data))
        out.unlink(missing_ok=True)
        try:
            clean_file(model, src, out, asf=cmu / "07" / "07.asf", fps=120.0)
        except MocapFormatError as err:
            assert str(src) in str(err)
            outcomes["refused"] += 1
            continue
        outcomes["written"] += 1
        before, after = bytes(data).decode(), out.read_bytes().decode()
        for line, _ in changed_tokens(before, after):
            first = before.split("\n")[line].split()[0]
            assert first in ("lradius", "rradius") if kind == "amc" else line > 3
    assert outcomes["written"] and outcomes["refused"]


def test_an_implausible_amc_value_is_replaced_and_counted_or_kept_when_nothing_is_known(
        shipped, cmu, tmp_path):
    lines = (cmu / "07" / "07_01.amc").read_text().split("\n")
    at = next(i for i, line in enumerate(lines) if line.startswith("lradius"))
    lines[at] = "lradius 1000"
    src = tmp_path / "07_01.amc"
    src.write_text("\n".join(lines))
    asf = cmu / "07" / "07.asf"
    report = clean_file(shipped, src, tmp_path / "a.amc", asf=asf, fps=120.0)
    assert report.rejected["left"] == 1 and report.filled["left"] == 1
    assert (tmp_path / "a.amc").read_text().split("\n")[at] != "lradius 1000"
    report = clean_file(Unknowable(), src, tmp_path / "b.amc", asf=asf, fps=120.0)
    assert report.filled["left"] == 0 and report.still_missing["left"] == 1
    assert (tmp_path / "b.amc").read_text() == src.read_text()  # the file's value is kept


def test_an_amc_without_elbow_bones_is_an_error_listing_its_bones(cmu, tmp_path, capsys):
    lines = (cmu / "07" / "07_01.amc").read_text().split("\n")
    kept = [line for line in lines if not line.startswith(("lradius", "rradius"))]
    src = tmp_path / "07_01.amc"
    src.write_text("\n".join(kept))
    assert main(["clean", str(src), "-o", str(tmp_path / "o.amc"), "--asf",
                 str(cmu / "07" / "07.asf"), "--fps", "120"]) == 1
    err = capsys.readouterr().err
    assert "no elbow bone (lradius, rradius)" in err and "lhumerus" in err
