"""``bvh``: at close, a copy of the replayed BVH whose elbow flexion is the cleaned stream.

Options: ``source`` (the BVH the daemon replays, required), ``fps`` (override of its Frame Time),
``path`` (output, default ``SOURCE_clean.bvh``). Seq ``k`` is grid frame ``k`` of the source at
30 fps; the correction is read back at the source's own frames as ``mocapfilter clean`` does. Only
the text of the elbow joints' rotation values changes
(:func:`mocapfilter.skeleton.elbow_edit.set_elbow` keeps twist and plane; every other byte stays
as it was), and frames no cleaned frame reached keep their values exactly.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mocapfilter.daemon.plugins.base import PluginError, TakePlugin, float_option
from mocapfilter.models.cleanfile import write_bvh_elbows
from mocapfilter.skeleton.angles import SIDES, drop_implausible
from mocapfilter.skeleton.anglestream import AngleStream
from mocapfilter.skeleton.bvh import Bvh, find_arm, read_bvh
from mocapfilter.skeleton.elbow_edit import set_elbow
from mocapfilter.skeleton.sources import native_stream

log = logging.getLogger(__name__)


class BvhPlugin(TakePlugin):
    name = "bvh"

    def __init__(self, source: str | None = None, fps: Any = None, path: str | None = None,
                 **options: Any) -> None:
        super().__init__(**options)
        if not source or not Path(source).is_file():
            raise PluginError(f"the bvh plugin needs source=FILE.bvh, the BVH the daemon replays "
                              f"(got {source!r})")
        self.source = Path(source)
        self.bvh = read_bvh(self.source)
        self.fps = float_option("fps", fps) or self.bvh.fps
        self.arms = {side: arm for side in SIDES if (arm := find_arm(self.bvh, side)) is not None}
        if not self.arms:
            raise PluginError(f"{self.source} has no arm (shoulder, elbow and wrist joints)")
        probe = Bvh(self.bvh.joints, self.bvh.root, self.bvh.frame_time, self.bvh.motion[:1].copy())
        for side in self.arms:  # find an arm that cannot take a new flexion now, not at the end
            try:
                set_elbow(probe, side, np.zeros(len(probe)))
            except ValueError as exc:
                raise PluginError(f"{self.source}: {exc}") from None
        stream = native_stream(self.source, fps=self.fps)
        self.values = np.column_stack([drop_implausible(getattr(stream, side))[0] for side in SIDES])
        self.path = Path(path) if path else Path(f"{self.source.stem}_clean.bvh")

    def write(self) -> None:
        curve = self.take.at_source_frames(self.values, self.fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_bvh_elbows(self.source, self.path,
                         AngleStream.from_angles(curve[:, 0], curve[:, 1], self.fps), None)
        log.info("bvh plugin: wrote %s (%d cleaned frames)", self.path, len(self.take))
