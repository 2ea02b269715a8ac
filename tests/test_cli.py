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


@pytest.mark.parametrize("fps", ["nan", "0.001", "-30", "2000"])
def test_angles_refuses_a_rate_flag_outside_1_to_1000_fps(cmu, capsys, fps):
    assert main(["angles", str(cmu / "07" / "07_01.amc"), f"--fps={fps}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fps" in err[0] and "1-1000 fps" in err[0]


def test_angles_rejects_implausible_samples_and_counts_them(tmp_path, capsys):
    src = tmp_path / "in.csv"
    src.write_text("frame,time,left,right\n0,0.0,10,20\n1,0.1,1e300,21\n2,0.2,12,-1000\n"
                   "3,0.3,13,23\n")
    out = tmp_path / "out.csv"
    assert main(["angles", str(src), "--source-rate", "-o", str(out)]) == 0
    stream = read_angle_csv(out)
    np.testing.assert_array_equal(np.isnan(stream.left), [False, True, False, False])
    np.testing.assert_array_equal(np.isnan(stream.right), [False, False, True, False])
    err = capsys.readouterr().err
    assert "left          1        1" in err and "right         1        1" in err


@pytest.mark.parametrize("rate", ["0", "0.001", "nan", "5000"])
def test_a_cmu_index_rate_outside_1_to_1000_fps_is_an_error(cmu, tmp_path, capsys, rate):
    trial = tmp_path / "07"
    trial.mkdir()
    (trial / "07_01.amc").write_bytes((cmu / "07" / "07_01.amc").read_bytes())
    (trial / "07.asf").write_bytes((cmu / "07" / "07.asf").read_bytes())
    (tmp_path / "index.csv").write_text('"Subject","Trial #","Motion Description","framerate"\n'
                                        f'7,1,"walk",{rate}\n')
    assert main(["angles", str(trial / "07_01.amc")]) == 1
    err = capsys.readouterr().err
    assert "index.csv gives" in err and "1-1000 fps" in err
