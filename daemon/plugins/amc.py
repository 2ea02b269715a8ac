"""``amc``: at close, a copy of the replayed AMC whose elbows are the cleaned stream.

Options: ``source`` (the AMC the daemon replays, required), ``asf`` (its skeleton; default the one
``.asf`` beside it), ``fps`` (the AMC's rate; default from the CMU ``index.csv``), ``path`` (output,
default ``SOURCE_clean.amc``). Seq ``k`` is grid frame ``k`` of the source at 30 fps; the
correction is read back at the source's own frames as ``mocapfilter clean`` does. Only the text of
the ``rx`` of ``lradius`` and ``rradius`` changes (every other byte stays as it was); frames no
cleaned frame reached (lost, or the stream stopped early) keep theirs.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mocapfilter.daemon.plugins.base import PluginError, TakePlugin, float_option
from mocapfilter.models.cleanfile import write_amc_elbows
from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.angles import ELBOW_BONE, SIDES, drop_implausible
from mocapfilter.skeleton.anglestream import AngleStream
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.cmu import cmu_fps
from mocapfilter.skeleton.sources import find_asf, native_stream

log = logging.getLogger(__name__)


class AmcPlugin(TakePlugin):
    name = "amc"

    def __init__(self, source: str | None = None, asf: str | None = None, fps: Any = None,
                 path: str | None = None, **options: Any) -> None:
        super().__init__(**options)
        if not source or not Path(source).is_file():
            raise PluginError(f"the amc plugin needs source=FILE.amc, the AMC the daemon replays "
                              f"(got {source!r})")
        self.source = Path(source)
        asf_path = asf or find_asf(self.source)
        if asf_path is None:
            raise PluginError(f"{self.source}: pass asf=FILE.asf (no single .asf beside it)")
        self.fps = float_option("fps", fps) or cmu_fps(self.source)
        if self.fps is None:
            raise PluginError(f"{self.source}: AMC stores no frame rate and the trial is not in a "
                              f"CMU index.csv: pass fps=RATE")
        self.asf = Path(asf_path)
        motion = read_amc(self.source, read_asf(self.asf), self.fps)  # now: a bad file fails early
        if not any(ELBOW_BONE[side] in motion.channels for side in SIDES):
            raise PluginError(f"{self.source} has no elbow bones ({', '.join(ELBOW_BONE.values())})")
        stream = native_stream(self.source, asf=self.asf, fps=self.fps)
        self.values = np.column_stack([drop_implausible(getattr(stream, side))[0] for side in SIDES])
        self.path = Path(path) if path else Path(f"{self.source.stem}_clean.amc")

    def write(self) -> None:
        curve = self.take.at_source_frames(self.values, self.fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_amc_elbows(self.source, self.path, self.asf, self.fps,
                         AngleStream.from_angles(curve[:, 0], curve[:, 1], self.fps))
        log.info("amc plugin: wrote %s (%d cleaned frames)", self.path, len(self.take))
