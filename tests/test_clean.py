"""``mocapfilter clean`` on angle-stream CSV, AMC and BVH: same format out, only elbows changed."""

from __future__ import annotations

import numpy as np
import pytest

from mocapfilter.daemon.cli import main
from mocapfilter.models.cleanfile import back_to_rate, clean_file
from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.anglestream import AngleStream, read_angle_csv, write_angle_csv
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.bvh import elbows_from_bvh, find_arm, read_bvh, write_bvh
from mocapfilter.skeleton.convert import amc_to_bvh
from tests.modelkit import random_models


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return random_models(tmp_path_factory.mktemp("m"))["default"]


@pytest.mark.train
@pytest.mark.parametrize("n", [0, 1, 5, 19, 20, 21, 100])
def test_csv_of_any_length_and_with_a_whole_arm_missing(model, tmp_path, n):
    left = np.linspace(10, 60, n)
    right = np.full(n, np.nan)
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_angle_csv(AngleStream.from_angles(left, right, 30.0), src)
    cleaned = clean_file(model, src, dst)
    again = read_angle_csv(dst)
    assert len(again) == n and np.all(np.isfinite(again.left)) and np.all(np.isfinite(again.right))
    np.testing.assert_array_equal(again.left, cleaned.left)
    np.testing.assert_allclose(again.left, model.clean(np.column_stack([left, right]))[:, 0])


@pytest.mark.train
def test_amc_keeps_every_channel_but_the_elbows(model, tmp_path, cmu):
    asf = cmu / "07" / "07.asf"
    src = cmu / "07" / "07_01.amc"
    out = tmp_path / "clean.amc"
    clean_file(model, src, out, asf=asf, fps=120.0)
    skeleton = read_asf(asf)
    before, after = read_amc(src, skeleton), read_amc(out, skeleton)
    assert list(before.channels) == list(after.channels)
    for name in before.channels:
        if name in ("lradius", "rradius"):
            assert not np.array_equal(before.channels[name], after.channels[name])
        else:
            np.testing.assert_array_equal(before.channels[name], after.channels[name])
    np.testing.assert_array_equal(before.frames, after.frames)
    assert after.comments == before.comments


@pytest.mark.train
def test_bvh_keeps_every_channel_but_the_elbow_joints(model, tmp_path, cmu):
    skeleton = read_asf(cmu / "07" / "07.asf")
    bvh = amc_to_bvh(skeleton, read_amc(cmu / "07" / "07_02.amc", skeleton), 120.0)
    src, out = tmp_path / "in.bvh", tmp_path / "out.bvh"
    write_bvh(bvh, src)
    cleaned = clean_file(model, src, out)
    before, after = read_bvh(src), read_bvh(out)
    keep = np.ones(before.n_channels, dtype=bool)
    for side in ("left", "right"):
        keep[before.channel_index(find_arm(before, side)[1])] = False
    np.testing.assert_array_equal(before.motion[:, keep], after.motion[:, keep])
    elbows = elbows_from_bvh(after)
    curve = back_to_rate(np.column_stack([cleaned.left, cleaned.right]), 120.0, len(before))
    np.testing.assert_allclose(elbows["left"], curve[:, 0], atol=1e-6)
    np.testing.assert_allclose(elbows["right"], curve[:, 1], atol=1e-6)


def test_clean_command_with_the_shipped_default_model(tmp_path, capsys):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    left = 30 + 20 * np.sin(np.arange(90) / 5)
    left[30:45] = np.nan
    write_angle_csv(AngleStream.from_angles(left, left + 5, 30.0), src)
    assert main(["clean", str(src), "-o", str(dst)]) == 0
    assert np.all(np.isfinite(read_angle_csv(dst).left))
    assert "cleaned" in capsys.readouterr().err


def test_clean_command_reports_bad_input_and_unknown_models(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,time,left,right\n0,0,1,2\n1,0.03,abc,2\n")
    assert main(["clean", str(bad), "-o", str(tmp_path / "o.csv")]) == 1
    assert "bad.csv:3" in capsys.readouterr().err
    good = tmp_path / "good.csv"
    good.write_text("frame,time,left,right\n0,0,1,2\n")
    assert main(["clean", str(good), "-o", str(tmp_path / "o.csv"), "--model", "nope"]) == 1
    assert "no model 'nope'" in capsys.readouterr().err
