"""ASF/AMC reading, forward kinematics and elbow angles on every CMU trial in ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocapfilter.skeleton.amc import format_amc, parse_amc, read_amc, write_amc
from mocapfilter.skeleton.angles import elbows_from_amc, elbows_from_asf_positions, flexion_from_positions
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.cmu import cmu_fps
from mocapfilter.skeleton.kinematics import forward_kinematics
from tests.conftest import CMU

SUBJECTS = ("07", "09", "35", "49", "79")


def trials(subject: str) -> list[Path]:
    return sorted((CMU / subject).glob("*.amc"))


@pytest.mark.parametrize("subject", SUBJECTS)
def test_elbow_from_rx_equals_elbow_from_positions_on_every_frame(cmu, subject):
    skeleton = read_asf(cmu / subject / f"{subject}.asf")
    files = trials(subject)
    assert files, f"no AMC files for subject {subject}"
    frames = 0
    for path in files:
        motion = read_amc(path, skeleton)
        from_rx = elbows_from_amc(motion, skeleton)
        from_pos = elbows_from_asf_positions(forward_kinematics(skeleton, motion))
        for side in ("left", "right"):
            assert np.all(np.isfinite(from_rx[side]))
            err = np.abs(from_rx[side] - from_pos[side])
            assert err.max() < 0.01, f"{path.name} {side}: {err.max():.4f} deg"
        frames += len(motion)
    assert frames > 100


def test_frame_counts_and_rates_match_the_cmu_index(cmu):
    skeleton = read_asf(cmu / "79" / "79.asf")
    total = sum(len(read_amc(p, skeleton)) for p in trials("79"))
    assert total == 82258  # the figure the foundation issue states for subject 79
    assert cmu_fps(cmu / "79" / "79_01.amc") == 60.0
    assert cmu_fps(cmu / "07" / "07_01.amc") == 120.0


def test_first_frame_values_of_07_01(cmu):
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(cmu / "07" / "07_01.amc", skeleton)
    assert motion.frames[0] == 1
    assert motion.channels["lradius"][0, 0] == 47.7499
    assert motion.channels["rradius"][0, 0] == 18.5852
    np.testing.assert_array_equal(motion.channels["root"][0],
                                  [8.87208, 15.7511, -31.7081, 5.5217, 4.9122, 3.70117])
    assert motion.comments[0].startswith("#!OML:ASF")


def test_forward_kinematics_is_anatomically_plausible_on_a_walk(cmu):
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(cmu / "07" / "07_01.amc", skeleton)
    pos = forward_kinematics(skeleton, motion)
    up = pos["head"][:, 1] - pos["root"][:, 1]
    assert np.all(up > 5)  # head above the hips (y is up in CMU), in ASF units
    # Each foot's lowest point over the walk touches about the same floor height.
    floor_l, floor_r = pos["ltoes"][:, 1].min(), pos["rtoes"][:, 1].min()
    assert abs(floor_l - floor_r) < 1.0
    # Bone lengths are preserved by the rotations.
    length = np.linalg.norm(pos["lradius"] - pos["lhumerus"], axis=1)
    np.testing.assert_allclose(length, skeleton.bones["lradius"].length, rtol=1e-9)
    # A walk moves the root forward well over a metre (units: 0.45 -> inches/0.45).
    travel = np.linalg.norm(pos["root"][-1, [0, 2]] - pos["root"][0, [0, 2]])
    assert travel > 20


@pytest.mark.parametrize("subject", SUBJECTS)
def test_amc_round_trip_is_lossless(cmu, subject, tmp_path):
    skeleton = read_asf(cmu / subject / f"{subject}.asf")
    path = trials(subject)[0]
    motion = read_amc(path, skeleton)
    write_amc(motion, tmp_path / "copy.amc")
    again = read_amc(tmp_path / "copy.amc", skeleton)
    np.testing.assert_array_equal(motion.frames, again.frames)
    assert list(motion.channels) == list(again.channels)
    for name in motion.channels:
        np.testing.assert_array_equal(motion.channels[name], again.channels[name])
    write_amc(again, tmp_path / "copy2.amc")
    assert (tmp_path / "copy.amc").read_text() == (tmp_path / "copy2.amc").read_text()


def test_amc_with_any_subset_of_bones_per_frame_round_trips():
    text = ":FULLY-SPECIFIED\n:RADIANS\n1\nroot 0 0 0 0.1 0.2 0.3\nlradius 0.5\n2\nlradius 0.25\n"
    motion = parse_amc(text)
    assert motion.angle_unit == "rad"
    assert np.isnan(motion.channels["root"][1]).all()
    np.testing.assert_allclose(elbows_from_amc(motion)["left"], np.degrees([0.5, 0.25]))
    assert np.isnan(elbows_from_amc(motion)["right"]).all()
    again = parse_amc(format_amc(motion))
    for name in motion.channels:
        np.testing.assert_array_equal(motion.channels[name], again.channels[name])


def test_flexion_from_positions_known_angles():
    shoulder = np.zeros((4, 3))
    elbow = np.tile([1.0, 0.0, 0.0], (4, 1))
    wrist = np.array([[2, 0, 0], [1, 1, 0], [1, 0, 0.0], [np.nan, 0, 0]])
    got = flexion_from_positions(shoulder, elbow, wrist)
    np.testing.assert_allclose(got[:2], [0.0, 90.0], atol=1e-12)
    assert np.isnan(got[2])  # zero-length forearm: no angle, not a guess
    assert np.isnan(got[3])


def test_implausible_angles_become_counted_missing_samples() -> None:
    from mocapfilter.skeleton.angles import PLAUSIBLE_RANGE, drop_implausible

    lo, hi = PLAUSIBLE_RANGE
    x = np.array([10.0, np.nan, 1e300, -np.inf, np.inf, hi, lo, hi + 1e-9, lo - 1.0, 1000.0])
    out, count = drop_implausible(x)
    assert count == 6
    assert np.array_equal(np.isnan(out), [False, True, True, True, True, False, False, True, True, True])
    assert out[0] == 10.0 and out[5] == hi and out[6] == lo
    assert x[2] == 1e300  # the input is not changed
