"""The depthai graph code is type-checked against depthai's own stubs (it cannot run without a
camera here, so the stubs are what keeps it honest)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEPTHAI_CODE = ["daemon/camera.py", "replay/session_source.py"]


def test_depthai_graph_code_type_checks_against_the_depthai_stubs() -> None:
    result = subprocess.run([sys.executable, "-m", "mypy", "--strict", "--follow-imports=silent",
                             "--ignore-missing-imports", "--no-incremental", *DEPTHAI_CODE],
                            cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success: no issues found in 2 source files" in result.stdout


def test_the_type_check_really_sees_depthai(tmp_path) -> None:
    """A wrong depthai call must fail: proof the stubs are read, not skipped."""
    bad = tmp_path / "bad_graph.py"
    bad.write_text("import depthai as dai\n\n\ndef f(p: dai.Pipeline) -> None:\n"
                   "    p.create(dai.node.Sync).setSyncThreshold(0.5)\n")
    result = subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent",
                             "--no-incremental", str(bad)], cwd=ROOT, capture_output=True, text=True,
                            timeout=240)
    assert result.returncode == 1 and 'incompatible type "float"; expected "timedelta"' in result.stdout
