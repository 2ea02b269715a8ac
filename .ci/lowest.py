"""Print a pip constraints file pinning each runtime dependency of pyproject.toml, and those of the
plugin extras (every extra but train and dev), to its lower bound.

``pip install -c <this output> -e '.[dev]'`` then installs the oldest versions the project says
it works with, so CI can check that the bounds are true (pip has no "lowest" resolution of its own).
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
NOT_RUNTIME = ("train", "dev")  # extras whose lowest versions this does not check


def lowest(requirements: list[str]) -> list[str]:
    """``["numpy>=1.26", ...]`` -> ``["numpy==1.26", ...]``; a requirement without ``>=`` is an error."""
    pins = []
    for requirement in requirements:
        match = re.match(r"([A-Za-z0-9_.-]+)\s*>=\s*([0-9][0-9A-Za-z.]*)", requirement)
        if match is None:
            raise SystemExit(f"{PYPROJECT}: dependency {requirement!r} has no '>=' lower bound")
        pins.append(f"{match.group(1)}=={match.group(2)}")
    return pins


if __name__ == "__main__":
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    extras = [r for name, group in project["optional-dependencies"].items()
              if name not in NOT_RUNTIME for r in group]
    sys.stdout.write("\n".join(lowest(project["dependencies"] + extras)) + "\n")
