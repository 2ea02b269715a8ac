"""`mocapfilter angles`: rates checked at the edge (flags, the CMU index), implausible samples
rejected and counted."""

from __future__ import annotations

import numpy as np
import pytest

from mocapfilter.daemon.cli import main
from mocapfilter.skeleton.anglestream import read_angle_csv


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
