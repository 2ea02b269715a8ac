"""The mocapfilter command line, run as a real subprocess and in-process."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mocapfilter.daemon.cli import build_parser, main
from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.anglestream import read_angle_csv
from mocapfilter.skeleton.asf import read_asf


def test_help_lists_only_working_commands():
    out = subprocess.run([sys.executable, "-m", "mocapfilter.daemon.cli", "--help"], capture_output=True,
                         text=True, check=True).stdout
    commands = set(build_parser()._subparsers._group_actions[0].choices)
    for name in commands:
        assert name in out
    assert "angles" in commands


def test_angles_of_a_cmu_amc_at_30_fps(cmu, tmp_path):
    out = tmp_path / "a.csv"
    assert main(["angles", str(cmu / "07" / "07_01.amc"), "-o", str(out)]) == 0
    stream = read_angle_csv(out)
    motion = read_amc(cmu / "07" / "07_01.amc", read_asf(cmu / "07" / "07.asf"))
    assert stream.fps == 30.0
    np.testing.assert_array_equal(stream.left, motion.channels["lradius"][::4, 0])
    np.testing.assert_array_equal(stream.right, motion.channels["rradius"][::4, 0])


def test_angles_at_the_source_rate_with_explicit_asf(cmu, tmp_path):
    out = tmp_path / "a.csv"
    assert main(["angles", str(cmu / "79" / "79_05.amc"), "--asf", str(cmu / "79" / "79.asf"),
                 "--source-rate", "-o", str(out)]) == 0
    assert read_angle_csv(out).fps == 60.0


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "x.amc"
    bad.write_text(":DEGREES\n1\nroot 1 2 3 4 5 6\nlradius abc\n")
    asf = tmp_path / "none.asf"
    code = main(["angles", str(bad), "--asf", str(asf), "--fps", "120"])
    assert code == 1
    assert "none.asf" in capsys.readouterr().err


def test_amc_without_rate_asks_for_fps(tmp_path, capsys, cmu):
    amc = tmp_path / "take.amc"
    amc.write_text((cmu / "07" / "07_01.amc").read_text())
    assert main(["angles", str(amc), "--asf", str(cmu / "07" / "07.asf")]) == 1
    assert "--fps" in capsys.readouterr().err


def test_bad_config_is_reported_with_its_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[stream]\nfps = -1\n")
    assert main(["--config", str(cfg), "angles"]) == 2
    assert "[stream].fps" in capsys.readouterr().err


def test_unknown_command_exits_with_usage():
    with pytest.raises(SystemExit) as info:
        main(["frobnicate"])
    assert info.value.code == 2
