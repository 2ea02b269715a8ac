"""Kinect v1 PRECOG CSV: every recording in ../shared, elbows, the empty take, malformed copies."""

from __future__ import annotations

import numpy as np
import pytest

from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.precog import JOINTS, parse_precog_csv, precog_elbows, read_precog_csv
from tests.conftest import SHARED, need

PRECOG = SHARED / "data" / "kinect" / "precog"


@pytest.fixture(scope="module")
def recordings():
    files = sorted(need(PRECOG).glob("Seq*.csv"))
    assert len(files) == 36
    return {path.stem: read_precog_csv(path) for path in files}


def test_every_file_reads_with_its_frames_and_labels(recordings):
    assert sum(len(r) for r in recordings.values()) == 9612  # ../shared/README.md
    for name, rec in recordings.items():
        lines = (PRECOG / f"{name}.csv").read_text().strip().splitlines()
        assert rec.positions.shape == (len(lines) - 1, 20, 3), name
        assert np.all(np.isfinite(rec.positions)) and set(np.unique(rec.labels)) <= set(range(9))
        assert rec.path == str(PRECOG / f"{name}.csv")


def test_elbows_are_missing_only_in_the_all_zero_take(recordings):
    for name, rec in recordings.items():
        elbows = precog_elbows(rec)
        for side in ("left", "right"):
            angle = elbows[side]
            if name == "Seq4_10":  # every joint (0, 0, 0): nothing was tracked
                assert np.all(np.isnan(angle))
            else:
                assert np.all((angle >= 0) & (angle <= 180)), (name, side)


def test_the_jitter_is_as_documented(recordings):
    """The median robust SD of the residual around a 9-frame quadratic smooth is about 2 deg per
    arm, with heavy tails (../shared/README.md: 2.1 / 1.95 robust, 5.4 / 4.2 plain)."""
    from numpy.lib.stride_tricks import sliding_window_view

    pos = np.arange(-4, 5) / 4.0
    vander = np.vander(pos, 3, increasing=True)
    kernel = (vander @ np.linalg.pinv(vander))[4]
    robust, plain = [], []
    for name, rec in recordings.items():
        if name == "Seq4_10":
            continue
        for side in ("left", "right"):
            x = precog_elbows(rec)[side]
            r = x[4:-4] - sliding_window_view(x, 9) @ kernel
            robust.append(1.4826 * np.median(np.abs(r - np.median(r))))
            plain.append(np.std(r))
    assert 1.5 < np.median(robust) < 2.6 and np.median(plain) > 2 * np.median(robust)


def test_geometry_and_a_lost_joint():
    header = "; ".join(JOINTS)
    arm = ["0 0 1"] * 20
    arm[4], arm[5], arm[6] = "0 1 2", "1 1 2", "1 2 2"  # left: a right angle
    arm[8], arm[9], arm[10] = "0 1 2", "0 0 0", "1 2 2"  # right elbow lost
    rec = parse_precog_csv(header + "\n" + ";".join(arm) + ";3")
    elbows = precog_elbows(rec)
    assert elbows["left"][0] == pytest.approx(90.0) and np.isnan(elbows["right"][0])
    assert rec.labels.tolist() == [3]


@pytest.mark.parametrize(("line", "message"), [
    (";".join(["1 2 3"] * 19) + ";0", r":3: expected 20 joints 'x y z' and an action label"),
    (";".join(["1 2 3"] * 19 + ["1 2"]) + ";0", r":3: expected 'x y z' for FootRight"),
    (";".join(["1 2 3"] * 19 + ["1 2 nan"]) + ";0", r":3: expected a number for z of FootRight"),
    (";".join(["1 2 3"] * 20) + ";x", r":3: expected an integer for the action label"),
])
def test_a_bad_line_names_file_and_line_and_keeps_the_frames_before(line, message):
    good = ";".join(["1 2 3"] * 20) + ";0"
    with pytest.raises(MocapFormatError, match=message) as caught:
        parse_precog_csv("; ".join(JOINTS) + "\n" + good + "\n" + line + "\n", "take.csv")
    assert len(caught.value.partial) == 1


def test_a_file_that_is_not_precog_says_so():
    with pytest.raises(MocapFormatError, match=r"take.csv:1: expected the header of the 20"):
        parse_precog_csv("frame,time,left,right\n0,0.0,1,2\n", "take.csv")
    with pytest.raises(MocapFormatError, match="no header line"):
        parse_precog_csv("\n\n", "take.csv")
