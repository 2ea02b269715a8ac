"""BVH reading, writing, forward kinematics and elbows; ASF/AMC -> BVH on every CMU trial."""

from __future__ import annotations

import random
import re
from datetime import timedelta
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from mocapfilter.skeleton import bvh as bvh_module
from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.angles import elbows_from_amc
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.bvh import (
    Bvh,
    BvhJoint,
    elbows_from_bvh,
    format_bvh,
    forward_kinematics_bvh,
    parse_bvh,
    read_bvh,
    write_bvh,
)
from mocapfilter.skeleton.convert import amc_to_bvh
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.kinematics import forward_kinematics
from mocapfilter.skeleton.rotations import axis_rotation
from tests.conftest import CMU, need

SUBJECTS = ("07", "09", "35", "49", "79")

# Line numbers matter: the malformed cases below name them.
SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 5 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 3 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0
1 2 3 10 20 30 40 50 60
-1 -2 -3 5 5 5 5 5 5
"""


def edit(text: str, line: int, new: str | None) -> str:
    """Replace 1-based ``line`` with ``new`` (None deletes it)."""
    lines = text.split("\n")
    if new is None:
        del lines[line - 1]
    else:
        lines[line - 1] = new
    return "\n".join(lines)


def insert(text: str, line: int, new: str) -> str:
    """Insert ``new`` so that it becomes 1-based ``line``."""
    lines = text.split("\n")
    lines.insert(line - 1, new)
    return "\n".join(lines)


def first_lines(text: str, count: int) -> str:
    return "\n".join(text.split("\n")[:count]) + "\n"


def assert_well_formed(bvh: Bvh) -> None:
    """What a successful parse promises: one motion column per channel, finite, a real rate."""
    assert bvh.motion.ndim == 2 and bvh.motion.shape[1] == bvh.n_channels
    assert np.all(np.isfinite(bvh.motion))
    assert bvh.frame_time > 0 and np.isfinite(bvh.fps)
    assert bvh.root in bvh.joints and bvh.joints[bvh.root].parent is None
    for name, joint in bvh.joints.items():
        assert joint.offset.shape == (3,)
        for child in joint.children:
            assert bvh.joints[child].parent == name


# ----------------------------------------------------------------------------- (a) every CMU trial


def convert_trial(skeleton, path, fps: float, tmp_path):
    motion = read_amc(path, skeleton)
    converted = amc_to_bvh(skeleton, motion, fps)
    out = tmp_path / (path.stem + ".bvh")
    write_bvh(converted, out)
    return motion, converted, read_bvh(out)


def assert_same_positions(skeleton, motion, back: Bvh, label: str) -> None:
    """BVH joint b's origin is the ASF start of bone b (its parent's end); End Sites the ends."""
    asf = forward_kinematics(skeleton, motion)
    bvh = forward_kinematics_bvh(back)
    parents = skeleton.parents()
    pairs = [("root", "root")] + [(b, parents[b]) for b in skeleton.order()]
    pairs += [(f"{b}/end", b) for b in skeleton.order() if not skeleton.hierarchy.get(b)]
    for bvh_name, asf_name in pairs:
        err = np.abs(bvh[bvh_name] - asf[asf_name]).max(initial=0.0)
        assert err < 1e-6, f"{label} {bvh_name}: {err:.3g} units"


@pytest.mark.parametrize("subject", SUBJECTS)
def test_every_cmu_trial_survives_bvh_with_the_same_positions_and_elbows(cmu, subject, tmp_path):
    skeleton = read_asf(cmu / subject / f"{subject}.asf")
    files = sorted((cmu / subject).glob("*.amc"))
    assert files, f"no AMC files for subject {subject}"
    fps = 60.0 if subject == "79" else 120.0
    for path in files:
        motion, converted, back = convert_trial(skeleton, path, fps, tmp_path)
        assert back.fps == pytest.approx(fps) and len(back) == len(motion)
        assert np.array_equal(back.motion, converted.motion), f"{path.name}: not lossless"
        assert_same_positions(skeleton, motion, back, path.name)
        from_rx = elbows_from_amc(motion, skeleton)
        from_bvh = elbows_from_bvh(back)
        for side in ("left", "right"):
            err = np.abs(from_bvh[side] - from_rx[side])
            assert np.all(err < 0.01), f"{path.name} {side}: {np.nanmax(err):.4f} deg"
        (tmp_path / (path.stem + ".bvh")).unlink()


@pytest.mark.parametrize("order", ["XYZ", "YZX", "ZYX", "XZY", "YXZ"])
def test_any_rotation_order_gives_the_same_positions(cmu, order):
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(cmu / "07" / "07_01.amc", skeleton)
    converted = amc_to_bvh(skeleton, motion, 120.0, rotation_order=order)
    assert converted.joints["lfemur"].channels == tuple(f"{a}rotation" for a in order)
    assert_same_positions(skeleton, motion, parse_bvh(format_bvh(converted)), order)


def test_converted_hierarchy_follows_the_asf(cmu):
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(cmu / "07" / "07_01.amc", skeleton)
    converted = amc_to_bvh(skeleton, motion, 120.0)
    assert list(converted.joints) == ["root", *skeleton.order()]
    root = converted.joints["root"]
    assert root.channels[:3] == ("Xposition", "Yposition", "Zposition")
    assert root.channels[3:] == ("Zrotation", "Xrotation", "Yrotation")
    humerus = skeleton.bones["lhumerus"]
    np.testing.assert_array_equal(converted.joints["lradius"].offset,
                                  humerus.direction * humerus.length)
    np.testing.assert_array_equal(converted.joints["lhipjoint"].offset, np.zeros(3))
    assert converted.joints["ltoes"].end_site is not None
    assert converted.joints["lfemur"].end_site is None
    np.testing.assert_array_equal(converted.channel("root", "Xposition"),
                                  motion.channels["root"][:, 0])


# ------------------------------------------------------------------------------- (b) lossless


def test_write_read_is_lossless_for_awkward_floats(tmp_path):
    rng = np.random.default_rng(7)
    motion = rng.normal(scale=1e3, size=(20, 9))
    motion[0] = [1e-300, 1e300, -0.0, 5e-324, 0.1, 1 / 3, -2.5e-8, 123456789.123456789, 0.0]
    joints = {
        "Hips": BvhJoint("Hips", np.array([0.1, 0.2, 1 / 3]),
                         ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation",
                          "Yrotation"), ["Chest"]),
        "Chest": BvhJoint("Chest", np.array([1e-17, 5.0, -7e22]),
                          ("Zrotation", "Xrotation", "Yrotation"), [],
                          np.array([0.0, 1 / 7, 0.0]), "Hips"),
    }
    original = Bvh(joints, "Hips", 1 / 120, motion)
    write_bvh(original, tmp_path / "a.bvh")
    back = read_bvh(tmp_path / "a.bvh")
    assert np.array_equal(back.motion, motion)
    assert back.frame_time == 1 / 120 and back.path == str(tmp_path / "a.bvh")
    for name, joint in joints.items():
        assert np.array_equal(back.joints[name].offset, joint.offset)
        assert back.joints[name].channels == joint.channels
    assert np.array_equal(back.joints["Chest"].end_site, joints["Chest"].end_site)


def test_read_write_read_is_identical_even_for_untidy_input():
    untidy = SMALL.replace("0.0333333", "0.033333333333333333333").replace(
        "1 2 3 10", "1.0000000000000001 +2 3E0 .1e2").replace("-1 -2", "-0 -2.")
    untidy = untidy.replace("\n", "\r\n").replace("\t", "  \t ")
    untidy = insert(untidy, 20, "   ")  # a blank line inside the frames
    first = parse_bvh(untidy)
    second = parse_bvh(format_bvh(first))
    assert np.array_equal(first.motion, second.motion)
    assert first.frame_time == second.frame_time
    assert format_bvh(first) == format_bvh(second)
    assert first.motion[1, :4].tolist() == [1.0, 2.0, 3.0, 10.0]


def test_a_byte_order_mark_is_skipped(tmp_path):
    (tmp_path / "bom.bvh").write_bytes(b"\xef\xbb\xbf" + SMALL.encode())
    assert np.array_equal(read_bvh(tmp_path / "bom.bvh").motion, parse_bvh(SMALL).motion)
    assert np.array_equal(parse_bvh("\ufeff" + SMALL).motion, parse_bvh(SMALL).motion)


def test_writer_uses_tabs_and_standard_layout():
    text = format_bvh(parse_bvh(SMALL))
    assert text.split("\n")[:13] == [
        "HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0.0 0.0 0.0",
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "\tJOINT Chest", "\t{", "\t\tOFFSET 0.0 5.0 0.0",
        "\t\tCHANNELS 3 Zrotation Xrotation Yrotation", "\t\tEnd Site", "\t\t{",
        "\t\t\tOFFSET 0.0 3.0 0.0", "\t\t}"]
    assert "Frames: 3\nFrame Time: 0.0333333\n" in text


def test_writer_refuses_what_bvh_cannot_hold():
    bvh = parse_bvh(SMALL)
    bvh.motion[1, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        format_bvh(bvh)
    bvh = parse_bvh(SMALL)
    bvh.joints["Chest"].children.append("Hips")
    with pytest.raises(ValueError, match="reached twice"):
        format_bvh(bvh)


def test_fast_and_slow_frame_paths_agree_on_a_real_file(cmu):
    skeleton = read_asf(cmu / "07" / "07.asf")
    motion = read_amc(cmu / "07" / "07_01.amc", skeleton)
    lines = format_bvh(amc_to_bvh(skeleton, motion, 120.0)).split("\n")
    body = lines.index("MOTION") + 3
    labels = [str(k) for k in range(len(lines[body].split()))]
    fast = bvh_module._frames_fast(lines[body:], len(labels), len(motion))
    slow, _ = bvh_module._frames_slow(lines, body, labels, len(motion), body - 1, None)
    assert fast is not None and np.array_equal(fast, slow)


# ------------------------------------------------------------- (c) unusual channels, hand-checked

UNUSUAL = """HIERARCHY
ROOT Hips
{
  OFFSET 1 2 3
  CHANNELS 6 Xrotation Yrotation Zrotation Zposition Xposition Yposition
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 0
    JOINT Arm
    {
      OFFSET 5 0 0
      CHANNELS 4 Xposition Zrotation Yposition Xrotation
      End Site
      {
        OFFSET 0 0 2
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.5
0 0 0 0 0 0 0 0 0 0
90 0 0 30 10 20 1 90 2 90
90 90 0 0 0 0 0 0 0 0
"""


def test_unusual_channel_orders_parse_and_move_as_worked_out_by_hand():
    bvh = parse_bvh(UNUSUAL)
    assert bvh.joints["Spine"].channels == ()
    assert bvh.channel_index("Spine") == slice(6, 6)
    assert bvh.channel_index("Arm") == slice(6, 10)
    assert bvh.fps == 2.0
    p = forward_kinematics_bvh(bvh)
    # Frame 0, rest: offsets add up.
    np.testing.assert_allclose(p["Hips"][0], [1, 2, 3])
    np.testing.assert_allclose(p["Spine"][0], [1, 12, 3])
    np.testing.assert_allclose(p["Arm"][0], [6, 12, 3])
    np.testing.assert_allclose(p["Arm/end"][0], [6, 12, 5])
    # Frame 1: root at offset + (X, Y, Z) = (1+10, 2+20, 3+30) whatever the column order, turned
    # 90 deg about X (y -> z). Spine: + Rx90 (0, 10, 0) = + (0, 0, 10) -> (11, 22, 43).
    # Arm: offset + its own translation (1, 2, 0) = (6, 2, 0), turned by Rx90 -> (6, 0, 2).
    # Arm's rotation is Rz90 @ Rx90 (listed order): (0, 0, 2) -> Rx90 -> (0, -2, 0) -> Rz90 ->
    # (2, 0, 0), then the parent's Rx90 leaves it (2, 0, 0): the end is at (19, 22, 45).
    # (The other product, Rx90 @ Rz90, would put it at (17, 22, 43).)
    np.testing.assert_allclose(p["Hips"][1], [11, 22, 33], atol=1e-12)
    np.testing.assert_allclose(p["Spine"][1], [11, 22, 43], atol=1e-12)
    np.testing.assert_allclose(p["Arm"][1], [17, 22, 45], atol=1e-12)
    np.testing.assert_allclose(p["Arm/end"][1], [19, 22, 45], atol=1e-12)
    # Frame 2: root Xrotation 90 then Yrotation 90 listed, so R = Rx90 @ Ry90. Spine offset
    # (0, 10, 0): Ry90 leaves it, Rx90 sends it to (0, 0, 10). Arm offset (5, 0, 0): Ry90 ->
    # (0, 0, -5), Rx90 -> (0, 5, 0); so Arm = (1, 2, 13) + (0, 5, 0).
    np.testing.assert_allclose(p["Spine"][2], [1, 2, 13], atol=1e-12)
    np.testing.assert_allclose(p["Arm"][2], [1, 7, 13], atol=1e-12)


def test_fk_rotation_matrices_match_skeleton_rotations():
    angles = np.linspace(-7.0, 7.0, 101)
    for axis in "XYZ":
        assert np.array_equal(bvh_module._axis_matrices(axis, angles),
                              axis_rotation(axis, angles))


def test_braces_on_the_name_line_and_names_with_spaces():
    text = UNUSUAL.replace("ROOT Hips\n{", "ROOT Hips {").replace("JOINT Arm", "JOINT Bip01 L Arm")
    text = text.replace("End Site\n      {", "end site {")
    bvh = parse_bvh(text)
    assert list(bvh.joints) == ["Hips", "Spine", "Bip01 L Arm"]
    assert bvh.joints["Bip01 L Arm"].end_site is not None
    assert np.array_equal(bvh.motion, parse_bvh(UNUSUAL).motion)


def test_zero_frames_and_zero_channels():
    empty = parse_bvh(first_lines(SMALL, 16) + "Frames: 0\nFrame Time: 0.01\n")
    assert empty.motion.shape == (0, 9)
    rigid = SMALL.replace("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                          "CHANNELS 0").replace("CHANNELS 3 Zrotation Xrotation Yrotation",
                                                "CHANNELS 0")
    rigid = first_lines(rigid, 18) + "\n\n\n"
    bvh = parse_bvh(rigid)
    assert bvh.motion.shape == (3, 0)
    np.testing.assert_allclose(forward_kinematics_bvh(bvh)["Chest/end"], [[0, 8, 0]] * 3)
    assert parse_bvh(format_bvh(bvh)).motion.shape == (3, 0)


# -------------------------------------------------------------------------------- elbow lookup


def arm_bvh(names: list[str], angle: float = 90.0) -> Bvh:
    """A chain root -> names[0] -> names[1] -> names[2]; the elbow bent by ``angle`` about Z."""
    joints = {"Hips": BvhJoint("Hips", np.zeros(3), ("Zrotation",), [])}
    parent = "Hips"
    for k, name in enumerate(names):
        channels = ("Zrotation",) if k == 1 else ()
        joints[name] = BvhJoint(name, np.array([0.0, 0, 0] if k == 0 else [3.0, 0, 0]),
                                channels, [], None, parent)
        joints[parent].children.append(name)
        parent = name
    return Bvh(joints, "Hips", 0.01, np.array([[0.0, 0.0], [0.0, angle]]))


@pytest.mark.parametrize("names", [
    ["lhumerus", "lradius", "lwrist"],
    ["LeftArm", "LeftForeArm", "LeftHand"],
    ["mixamorig:LeftArm", "mixamorig:LeftForeArm", "mixamorig:LeftHand"],
    ["LEFTUPARM", "LeftLowArm", "LeftHand"],
    ["l_shoulder", "l_elbow", "l_wrist"],
    ["LeftShoulder", "LeftElbow", "LeftWrist"],
])
def test_elbow_lookup_finds_common_names_and_misses_give_nan(names):
    elbows = elbows_from_bvh(arm_bvh(names, 90.0))
    np.testing.assert_allclose(elbows["left"], [0.0, 90.0], atol=1e-9)
    assert np.all(np.isnan(elbows["right"]))


def test_elbow_lookup_prefers_the_upper_arm_to_the_clavicle_and_takes_overrides():
    bvh = arm_bvh(["LeftShoulder", "LeftArm", "LeftForeArm"], 45.0)
    bvh.joints["LeftForeArm"].children.append("LeftHand")
    bvh.joints["LeftHand"] = BvhJoint("LeftHand", np.array([3.0, 0, 0]), (), [], None,
                                      "LeftForeArm")
    # LeftShoulder -> LeftArm is the bent joint here, so the real elbow (LeftForeArm) is straight.
    np.testing.assert_allclose(elbows_from_bvh(bvh)["left"], [0.0, 0.0], atol=1e-9)
    chosen = {"right": ("LeftShoulder", "LeftArm", "LeftForeArm")}
    np.testing.assert_allclose(elbows_from_bvh(bvh, chosen)["right"], [0.0, 45.0], atol=1e-9)
    with pytest.raises(KeyError, match="nothere"):
        elbows_from_bvh(bvh, {"left": ("LeftArm", "nothere", "LeftHand")})


# --------------------------------------------------------------------------- (d) malformed input

MALFORMED = [
    # (what, text, line, words the message must hold)
    ("truncated in the hierarchy", first_lines(SMALL, 13), 14, "truncated"),
    ("truncated after End Site", "\n".join(SMALL.split("\n")[:10]), 10, "truncated"),
    ("truncated after MOTION", first_lines(SMALL, 16), 17, "Frames"),
    ("truncated frame line", edit(SMALL, 21, "-1 -2 -3 5"), 21, "expected 9 values"),
    ("truncated: frames missing", first_lines(SMALL, 20), 21, "truncated"),
    ("missing HIERARCHY", edit(SMALL, 1, None), 1, "expected HIERARCHY"),
    ("missing MOTION", edit(SMALL, 16, None), 16, "expected MOTION"),
    ("missing MOTION at the end", first_lines(SMALL, 15), 16, "missing MOTION"),
    ("extra closing brace", insert(SMALL, 16, "}"), 16, "unbalanced braces"),
    ("missing closing brace", edit(SMALL, 14, None), 15, "unbalanced braces"),
    ("stray opening brace", insert(SMALL, 9, "\t\t{"), 9, "unbalanced braces"),
    ("unknown channel", edit(SMALL, 9, "CHANNELS 3 Zrotation Xrotation Wrotation"), 9,
     "unknown channel 'Wrotation'"),
    ("CHANNELS count", edit(SMALL, 9, "CHANNELS 4 Zrotation Xrotation Yrotation"), 9,
     "CHANNELS says 4 but lists 3"),
    ("CHANNELS count not a number", edit(SMALL, 9, "CHANNELS three Zrotation"), 9, "integer"),
    ("too many values", edit(SMALL, 20, "1 2 3 10 20 30 40 50 60 70"), 20,
     "expected 9 values (one per channel), got 10"),
    ("too few values", edit(SMALL, 20, "1 2 3 10 20 30 40 50"), 20,
     "expected 9 values (one per channel), got 8"),
    ("non-numeric value", edit(SMALL, 20, "1 2 3 10 abc 30 40 50 60"), 20,
     "Hips Xrotation, got 'abc'"),
    ("NaN", edit(SMALL, 19, "0 0 0 0 0 0 nan 0 0"), 19, "finite number, got 'nan'"),
    ("inf", edit(SMALL, 21, "-1 -2 -3 5 5 -inf 5 5 5"), 21, "finite number, got '-inf'"),
    ("overflow", edit(SMALL, 21, "-1 -2 -3 5 5 1e999 5 5 5"), 21, "infinity"),
    ("Frames too many", edit(SMALL, 17, "Frames: 4"), 22, "truncated"),
    ("Frames too few", edit(SMALL, 17, "Frames: 2"), 21, "more frame lines"),
    ("Frames negative", edit(SMALL, 17, "Frames: -1"), 17, ">= 0"),
    ("Frames missing", edit(SMALL, 17, None), 17, "expected 'Frames: N'"),
    ("Frame Time zero", edit(SMALL, 18, "Frame Time: 0"), 18, "> 0"),
    ("Frame Time negative", edit(SMALL, 18, "Frame Time: -0.1"), 18, "> 0"),
    ("Frame Time nan", edit(SMALL, 18, "Frame Time: nan"), 18, "Frame Time"),
    ("Frame Time a million", edit(SMALL, 18, "Frame Time: 1000000"), 18, "1-1000 fps"),
    ("Frame Time 10 kHz", edit(SMALL, 18, "Frame Time: 0.0001"), 18, "1-1000 fps"),
    ("Frame Time missing", edit(SMALL, 18, None), 18, "expected 'Frame Time: t'"),
    ("OFFSET count", edit(SMALL, 8, "\t\tOFFSET 0 5"), 8, "expected 3 value(s)"),
    ("OFFSET missing", edit(SMALL, 8, None), 13, "expected an OFFSET in joint 'Chest'"),
    ("duplicate joint", edit(SMALL, 6, "\tJOINT Hips"), 6, "duplicate joint name"),
    ("CHANNELS in End Site", insert(SMALL, 12, "CHANNELS 0"), 12, "End Site"),
    ("JOINT without a name", edit(SMALL, 6, "\tJOINT"), 6, "joint name"),
    ("second ROOT", insert(SMALL, 16, "ROOT Other"), 16, "second ROOT"),
    ("empty file", "", 1, "empty file"),
]


@pytest.mark.parametrize("what, text, line, words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_input_names_the_line(what, text, line, words):
    with pytest.raises(MocapFormatError) as info:
        parse_bvh(text, "bad.bvh")
    assert info.value.line == line, str(info.value)
    assert str(info.value).startswith(f"bad.bvh:{line}: "), str(info.value)
    assert words in str(info.value)


def test_errors_keep_the_frames_read_before_the_bad_line():
    with pytest.raises(MocapFormatError) as info:
        parse_bvh(edit(SMALL, 21, "-1 -2 -3 5 5 x 5 5 5"))
    partial = info.value.partial
    assert isinstance(partial, Bvh) and partial.frame_time == 0.0333333
    np.testing.assert_array_equal(partial.motion, parse_bvh(SMALL).motion[:2])
    with pytest.raises(MocapFormatError) as info:
        parse_bvh(first_lines(SMALL, 20))
    assert len(info.value.partial.motion) == 2
    with pytest.raises(MocapFormatError) as info:  # a broken hierarchy has nothing to keep
        parse_bvh(edit(SMALL, 9, "CHANNELS 1 Qrotation"))
    assert info.value.partial is None


def test_read_bvh_reports_undecodable_files(tmp_path):
    path = tmp_path / "bin.bvh"
    path.write_bytes(b"HIERARCHY\n\xff\xfe\n")
    with pytest.raises(MocapFormatError, match="UTF-8"):
        read_bvh(path)


# --------------------------------------------------------------------- (e) fuzzing real text

GARBAGE = ["", "nan", "NaN", "inf", "-inf", "abc", "1e999", "{", "}", "1.2.3", "--1", "1-2", "0x10",
           "Frames:", "Frame", "Time:", "JOINT", "End", "Site", "CHANNELS", "OFFSET", "MOTION",
           "ROOT", "HIERARCHY", "99999999999999999999", "-1", "0", "3", "\t", "\r", "é", "\x00"]
NUMBERS = ["7", "-0", "+.5", "1e3", "-2.5E-3", "1.", "12345678901234567890"]  # valid: keep it
MUTATIONS = ("delete line", "truncate", "replace token", "duplicate line", "swap lines",
             "insert brace", "insert blank")


@pytest.fixture(scope="module")
def real_text() -> str:
    """07_01 as BVH, first 50 frames (about 90 kB)."""
    folder = need(CMU / "07")
    skeleton = read_asf(folder / "07.asf")
    converted = amc_to_bvh(skeleton, read_amc(folder / "07_01.amc", skeleton), 120.0)
    converted.motion = converted.motion[:50]
    return format_bvh(converted)


def mutate(data: st.DataObject, text: str) -> str:
    kind = data.draw(st.sampled_from(MUTATIONS), label="mutation")
    lines = text.split("\n")
    pick_line = st.integers(0, len(lines) - 1)
    if kind == "truncate":
        return text[:data.draw(st.integers(0, len(text)), label="cut at")]
    if kind.startswith("insert"):
        at = data.draw(st.integers(0, len(text)), label="at")
        new = ["{", "}", " { ", "\n}\n"] if kind == "insert brace" else [" ", "\t", "\r", "\n"]
        return text[:at] + data.draw(st.sampled_from(new), label="inserted") + text[at:]
    if kind == "replace token":
        tokens = list(re.finditer(r"\S+", text))
        if not tokens:
            return text
        motion = text.find("MOTION") % (len(text) + 1)  # no MOTION left: all is hierarchy
        hierarchy = sum(1 for t in tokens if t.start() < motion)
        in_header = data.draw(st.booleans(), label="in the hierarchy")  # most tokens are frames
        last = hierarchy - 1 if in_header and hierarchy else len(tokens) - 1
        index = data.draw(st.integers(0, last), label="token")
        new = data.draw(st.sampled_from(GARBAGE) | st.sampled_from(NUMBERS) | st.text(max_size=4),
                        label="new")
        return text[:tokens[index].start()] + new + text[tokens[index].end():]
    i = data.draw(pick_line, label="line")
    if kind == "delete line":
        del lines[i]
    elif kind == "duplicate line":
        lines.insert(i, lines[i])
    else:
        j = data.draw(pick_line, label="other line")
        lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines)


@settings(max_examples=200, deadline=timedelta(seconds=2),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_mutated_real_files_parse_or_raise_mocap_format_error(real_text, data):
    text = real_text
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        text = mutate(data, text)
    try:
        parsed = parse_bvh(text, "fuzz.bvh")
    except MocapFormatError as err:
        event("MocapFormatError")
        assert err.path == "fuzz.bvh"
        assert err.line is None or 1 <= err.line <= text.count("\n") + 2
        if err.partial is not None:
            assert isinstance(err.partial, Bvh)
            assert err.partial.motion.shape[1] == err.partial.n_channels
        return
    event("parsed")
    assert_well_formed(parsed)
    positions = forward_kinematics_bvh(parsed)
    assert all(p.shape == (len(parsed), 3) for p in positions.values())
    again = parse_bvh(format_bvh(parsed))
    assert np.array_equal(again.motion, parsed.motion)
    with mock.patch.object(bvh_module, "_frames_fast", return_value=None):
        assert np.array_equal(parse_bvh(text).motion, parsed.motion)


NUMBERISH = st.text(alphabet="0123456789+-.eE \t", min_size=0, max_size=30)


@settings(max_examples=300, deadline=timedelta(seconds=1))
@given(lines=st.lists(NUMBERISH, min_size=1, max_size=6), width=st.integers(1, 4))
def test_the_fast_frame_path_never_accepts_what_the_slow_path_would_not(lines, width):
    fast = bvh_module._frames_fast(lines, width, len(lines))
    if fast is None:
        return
    labels = [str(k) for k in range(width)]
    slow, _ = bvh_module._frames_slow(["MOTION", *lines], 1, labels, len(lines), 1, None)
    assert np.array_equal(fast, slow)


@settings(max_examples=50, deadline=timedelta(seconds=2),
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32), crlf=st.booleans())
def test_any_whitespace_layout_reads_the_same_values(real_text, seed, crlf):
    rnd = random.Random(seed)  # thousands of choices: a seed keeps Hypothesis' input small
    blanks = [" ", "\t", "  ", " \t ", "\t\t"]
    lines = []
    for line in real_text.split("\n"):
        words = line.split()
        lines.append(rnd.choice(["", " ", "\t"]) + "".join(w + rnd.choice(blanks) for w in words))
        if rnd.random() < 0.05:
            lines.append(rnd.choice(["", " ", "\t \t"]))  # blank lines anywhere
    text = ("\r\n" if crlf else "\n").join(lines)
    parsed = parse_bvh(text)
    expected = parse_bvh(real_text)
    assert np.array_equal(parsed.motion, expected.motion)
    assert list(parsed.joints) == list(expected.joints)
    assert format_bvh(parsed) == format_bvh(expected)


def test_frame_lines_name_each_frames_line_in_the_text():
    fast = parse_bvh(SMALL)
    np.testing.assert_array_equal(fast.frame_lines, [18, 19, 20])
    spaced = parse_bvh(insert(SMALL, 21, ""))  # a blank line among the frames: the slow path
    np.testing.assert_array_equal(spaced.frame_lines, [18, 19, 21])
    np.testing.assert_array_equal(spaced.motion, fast.motion)


def test_a_bvh_with_no_arm_found_is_an_error_listing_its_joints():
    from mocapfilter.skeleton.bvh import resolve_arms

    bvh = parse_bvh(SMALL, "small.bvh")
    with pytest.raises(MocapFormatError, match="no arm .* the joints are: Hips, Chest; name them"):
        resolve_arms(bvh)
    with pytest.raises(MocapFormatError, match="left arm: no joint.s. 'Wrist'; the joints are"):
        resolve_arms(bvh, {"left": ("Hips", "Chest", "Wrist"), "right": None})
