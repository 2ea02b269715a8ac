"""The packages depend one way, skeleton <- models <- replay <- daemon, and the daemon's runtime
never loads the training half of models/ (torch, the benchmark)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("skeleton", "models", "replay", "daemon")  # each may import only itself and those before


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every ``mocapfilter.*`` module that ``path`` imports, anywhere in it, with its line."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
    return [(line, name) for line, name in found if name.startswith("mocapfilter.")]


def test_packages_depend_one_way() -> None:
    wrong = []
    for rank, package in enumerate(LAYERS):
        for path in sorted((ROOT / package).rglob("*.py")):
            for line, name in _imports(path):
                target = name.split(".")[1]
                if target in LAYERS and LAYERS.index(target) > rank:
                    wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)


def test_runtime_models_do_not_import_training() -> None:
    wrong = []
    for package in LAYERS:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "training" in path.parts or path.name == "cli.py":  # cli: train/eval load it lazily
                continue
            wrong += [f"{path.relative_to(ROOT)}:{line} imports {name}" for line, name in _imports(path)
                      if name.startswith("mocapfilter.models.training")]
    assert not wrong, "\n".join(wrong)


def test_a_daemon_user_loads_no_training_code_and_no_torch() -> None:
    code = ("import sys\n"
            "import mocapfilter.daemon.cli, mocapfilter.daemon.runner, mocapfilter.daemon.service\n"
            "import mocapfilter.models.cleanfile, mocapfilter.replay.source\n"
            "bad = sorted(m for m in sys.modules if m.startswith('mocapfilter.models.training')"
            " or m == 'torch')\n"
            "print(' '.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == ""
