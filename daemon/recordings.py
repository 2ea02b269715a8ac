"""Where ``record_start`` may write: new files, named by the client, inside one configured folder.

A control client names a file, never a path: ``take.jsonl`` or ``take.mcap`` (letters, digits,
``.``, ``_``, ``-``; starting with a letter or digit), created in ``[daemon].recordings_dir``. The
file is created exclusively (``O_EXCL``: an existing file, or a symbolic link of that name, is an
error, never overwritten or followed) relative to the folder's descriptor, so nothing outside the
folder is reached: no ``..``, no absolute path, no ``/proc/self/fd/1``, no folder created but the
configured one itself.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import BinaryIO

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
KINDS = (".jsonl", ".mcap")  # a JSONL capture of the raw angles, an RGB-D session
_CREATE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


class RecordingError(ValueError):
    """A recording name or folder that cannot be used; the message says why."""


class RecordingsFolder:
    """The folder recordings go to (``folder`` relative to the working directory at start)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder).absolute()

    def check_name(self, name: str) -> str:
        """``name`` if it is a recording's file name; its suffix says the kind."""
        if not NAME.fullmatch(name) or ".." in name or Path(name).suffix.lower() not in KINDS:
            raise RecordingError(
                f"record_start takes a file name like take.jsonl or take.mcap (letters, digits, "
                f"'.', '_', '-'; at most 128), created in [daemon].recordings_dir {self.folder}; "
                f"got {name!r}")
        return name

    def create(self, name: str) -> tuple[Path, BinaryIO]:
        """Create the new file ``name`` in the folder; (its path, the file open for writing)."""
        name = self.check_name(name)
        try:
            self.folder.mkdir(exist_ok=True)  # the folder itself, never its parents
            folder = os.open(self.folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as exc:
            raise RecordingError(f"[daemon].recordings_dir {self.folder}: {exc.strerror}") from None
        try:
            fd = os.open(name, _CREATE, 0o644, dir_fd=folder)
        except FileExistsError:
            raise RecordingError(f"{self.folder / name} exists: recordings never overwrite "
                                 "(choose another name)") from None
        except OSError as exc:
            raise RecordingError(f"cannot create {self.folder / name}: {exc.strerror}") from None
        finally:
            os.close(folder)
        return self.folder / name, os.fdopen(fd, "wb")
