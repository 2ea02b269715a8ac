"""The depthai graph code is type-checked against depthai's own stubs (it cannot run without a
camera here, so the stubs are what keeps it honest)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEPTHAI_CODE = ["mocapfilter.daemon.camera", "mocapfilter.replay.graph", "mocapfilter.replay.session_source"]
PACKAGES = ("daemon", "skeleton", "models", "replay")


def test_depthai_graph_code_type_checks_against_the_depthai_stubs(tmp_path) -> None:
    # mypy does not run the editable install's import hook, so it gets the installed layout as a
    # tree of links: mocapfilter/daemon -> daemon/, and so on.
    tree = tmp_path / "mocapfilter"
    tree.mkdir()
    for name in PACKAGES:
        (tree / name).symlink_to(ROOT / name, target_is_directory=True)
    modules = [arg for name in DEPTHAI_CODE for arg in ("-m", name)]
    result = subprocess.run([sys.executable, "-m", "mypy", "--strict", "--follow-imports=silent",
                             "--ignore-missing-imports", "--no-incremental", *modules],
                            cwd=tmp_path, capture_output=True, text=True, timeout=240,
                            env={**os.environ, "MYPYPATH": str(tmp_path)})
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"Success: no issues found in {len(DEPTHAI_CODE)} source files" in result.stdout


def test_the_type_check_really_sees_depthai(tmp_path) -> None:
    """A wrong depthai call must fail: proof the stubs are read, not skipped."""
    bad = tmp_path / "bad_graph.py"
    bad.write_text("import depthai as dai\n\n\ndef f(p: dai.Pipeline) -> None:\n"
                   "    p.create(dai.node.Sync).setSyncThreshold(0.5)\n")
    result = subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent",
                             "--no-incremental", str(bad)], cwd=ROOT, capture_output=True, text=True,
                            timeout=240)
    assert result.returncode == 1 and 'incompatible type "float"; expected "timedelta"' in result.stdout
