"""``plot``: at close, a PNG of the session like the paper's figures: per elbow, raw and cleaned.

One panel per elbow over capture time (s from the first frame): the raw samples dotted (gaps show
as gaps), the cleaned curve as a line. Options: ``path`` (default ``angles.png``), ``width``
(pixels, default 1000). Lost frames are gaps in both curves.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mocapfilter.daemon.plugins.base import TakePlugin, int_option
from mocapfilter.models.plot import Curve, plot_panels

log = logging.getLogger(__name__)


class PlotPlugin(TakePlugin):
    name = "plot"

    def __init__(self, path: str = "angles.png", width: Any = 1000, **options: Any) -> None:
        super().__init__(**options)
        self.path = Path(path)
        self.width = int_option("width", width, minimum=200)

    def write(self) -> None:
        got = self.take.received()
        # Put lost seqs back as NaN so lines break there instead of bridging the loss.
        seq = np.arange(got["seq"][0], got["seq"][-1] + 1)
        at = got["seq"] - seq[0]

        def grid(values: np.ndarray) -> np.ndarray:
            out = np.full(len(seq), np.nan)
            out[at] = values
            return out

        time = np.interp(seq, got["seq"], got["time"] - got["time"][0])
        panels = [(f"{side} elbow", [Curve("raw", grid(got[f"raw_{side}"]), dotted=True),
                                     Curve("cleaned", grid(got[side]))])
                  for side in ("left", "right")]
        plot_panels(self.path, time, panels, y_label="deg", width=self.width)
        log.info("plot plugin: wrote %s (%d frames)", self.path, len(self.take))
