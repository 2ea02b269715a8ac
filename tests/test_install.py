"""The wheel installs as one ``mocapfilter`` namespace: beside python-daemon (whose top-level module
is ``daemon``) both import, uninstalling mocapfilter leaves python-daemon whole, and a user's own
``models/`` folder in the working directory does not shadow the library.

A real wheel, a real venv, python-daemon from PyPI. To stay fast the venv sees the heavy runtime
dependencies (numpy, onnxruntime, opencv, ...) of this test's own environment through a ``.pth``
line instead of downloading them; mocapfilter itself comes only from the wheel.
"""

from __future__ import annotations

import importlib.metadata
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # builds a wheel and a venv: about 15 s
# The tests share one venv and run in file order: the last one uninstalls mocapfilter.


def _runtime_sites() -> set[str]:
    """The site-packages folders that hold mocapfilter's runtime dependencies in this environment."""
    sites = set()
    for requirement in importlib.metadata.requires("mocapfilter") or []:
        if "extra ==" in requirement:
            continue
        name = re.match(r"[A-Za-z0-9_.-]+", requirement).group(0)
        sites.add(str(importlib.metadata.distribution(name).locate_file("")))
    return sites


def _run(args: list[str], cwd: Path, what: str) -> str:
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, f"{what} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A fresh venv holding python-daemon and then the mocapfilter wheel, in that order."""
    tmp = tmp_path_factory.mktemp("install")
    source = tmp / "src"  # build from a copy: the build writes build/ and *.egg-info
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    _run([*pip, "wheel", "-q", "--no-deps", "-w", str(tmp / "wheels"), str(source)], tmp,
         "building the wheel")
    wheel = next((tmp / "wheels").glob("mocapfilter-*.whl"))
    with zipfile.ZipFile(wheel) as archive:
        top = {name.split("/")[0] for name in archive.namelist()}
    assert {name for name in top if not name.endswith(".dist-info")} == {"mocapfilter"}, \
        f"the wheel installs more than the mocapfilter namespace: {sorted(top)}"
    env = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    python = env / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                     tmp, "asking the venv for its site-packages").strip())
    (site / "zz_runtime_deps.pth").write_text("\n".join(sorted(_runtime_sites())) + "\n")
    target = [*pip, "--python", str(python), "install", "-q", "--retries", "1", "--timeout", "30"]
    _run([*target, "python-daemon"], tmp, "installing python-daemon from PyPI")
    _run([*target, "--no-deps", str(wheel)], tmp, "installing the mocapfilter wheel")
    return env


def _python(env: Path, code: str, cwd: Path) -> str:
    return _run([str(env / "bin" / "python"), "-c", code], cwd, f"python -c {code!r}")


LIBRARY_EXAMPLE = """
import numpy as np
from mocapfilter.models.inference import load_model
from mocapfilter.models.streaming import StreamingCleaner
from mocapfilter.skeleton.bvh import elbows_from_bvh, read_bvh
from importlib.resources import files

angles = elbows_from_bvh(read_bvh(files("mocapfilter.skeleton") / "data" / "sample_walk.bvh"))
raw = np.column_stack([angles["left"], angles["right"]])[:90]
model = load_model("default")
cleaned = model.clean(raw)
live = StreamingCleaner(model)
out = [row for left, right in raw for row in live.push(left, right)]
print(cleaned.shape[0], int(np.isfinite(cleaned).all()), len(out))
"""


def test_a_local_models_folder_does_not_shadow_the_library(venv, tmp_path):
    """The README's library example, run from a folder with the user's own models/ (and more)."""
    for own in ("models", "skeleton", "replay"):
        (tmp_path / own).mkdir()
        (tmp_path / own / "__init__.py").write_text("MINE = True\n")
    (tmp_path / "example.py").write_text(LIBRARY_EXAMPLE)
    out = _run([str(venv / "bin" / "python"), "example.py"], tmp_path, "the library example")
    assert out.split() == ["90", "1", str(90 - 20)], out  # 20 frames of latency still pending


def test_the_wheel_has_only_the_mocapfilter_namespace(venv):
    site = Path(_python(venv, "import sysconfig; print(sysconfig.get_path('purelib'))", venv)
                .strip())
    for bare in ("models", "replay", "skeleton"):
        assert not (site / bare).exists()
    assert "DaemonContext" in (site / "daemon" / "__init__.py").read_text()  # python-daemon's own
    assert (site / "mocapfilter" / "models" / "trained" / "default" / "gap.onnx").is_file()


def test_python_daemon_and_mocapfilter_both_import_and_uninstall_apart(venv, tmp_path):
    both = ("import daemon, mocapfilter.daemon.cli as cli; "
            "print(daemon.DaemonContext.__name__, cli.__file__)")
    out = _python(venv, both, tmp_path).split()
    assert out[0] == "DaemonContext" and "/site-packages/mocapfilter/daemon/cli.py" in out[1]
    help_text = _run([str(venv / "bin" / "mocapfilter"), "--help"], tmp_path, "mocapfilter --help")
    assert "replay" in help_text
    _run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "uninstall", "-y",
          "-q", "mocapfilter"], tmp_path, "uninstalling mocapfilter")
    assert _python(venv, "import daemon; print(daemon.DaemonContext.__name__)", tmp_path).strip() \
        == "DaemonContext"
    gone = subprocess.run([str(venv / "bin" / "python"), "-c", "import mocapfilter.daemon"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert gone.returncode != 0 and "No module named 'mocapfilter" in gone.stderr
