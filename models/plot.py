"""Line plots as PNG with OpenCV (a runtime dependency already), for docs figures and the plot plugin.

Deliberately small: a few named curves over time, axes with ticks, a legend; enough to show a raw,
a cleaned and an ideal elbow curve like the paper's figures, without pulling in matplotlib.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# BGR colours of the curves, in order: raw/corrupt grey, cleaned blue, ideal green, then others.
COLOURS = ((150, 150, 150), (200, 90, 20), (40, 160, 40), (30, 30, 200), (160, 40, 160), (0, 140, 220))
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass
class Curve:
    label: str
    values: np.ndarray  # (n,), NaN = not drawn
    dotted: bool = False


def _nice_ticks(lo: float, hi: float, count: int = 6) -> np.ndarray:
    span = max(hi - lo, 1e-9)
    step = 10 ** np.floor(np.log10(span / count))
    for mult in (1, 2, 5, 10):
        if span / (step * mult) <= count:
            step *= mult
            break
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9, step)


def _panel(img: np.ndarray, box: tuple[int, int, int, int], time: np.ndarray,
           curves: Sequence[Curve], title: str, y_label: str) -> None:
    x0, y0, x1, y1 = box
    finite = [c.values[np.isfinite(c.values)] for c in curves]
    values = np.concatenate([f for f in finite if f.size]) if any(f.size for f in finite) else np.zeros(1)
    lo, hi = float(values.min()), float(values.max())
    pad = max((hi - lo) * 0.08, 1.0)
    lo, hi = lo - pad, hi + pad
    t0, t1 = float(time[0]), float(time[-1]) if len(time) > 1 else float(time[0]) + 1.0

    def px(t: np.ndarray, v: np.ndarray) -> np.ndarray:
        xs = x0 + (t - t0) / max(t1 - t0, 1e-9) * (x1 - x0)
        ys = y1 - (v - lo) / (hi - lo) * (y1 - y0)
        return np.stack([xs, ys], -1)

    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    for tick in _nice_ticks(lo, hi):
        y = int(round(y1 - (tick - lo) / (hi - lo) * (y1 - y0)))
        cv2.line(img, (x0, y), (x1, y), (230, 230, 230), 1)
        cv2.putText(img, f"{tick:g}", (x0 - 48, y + 4), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for tick in _nice_ticks(t0, t1):
        x = int(round(x0 + (tick - t0) / max(t1 - t0, 1e-9) * (x1 - x0)))
        cv2.line(img, (x, y1), (x, y1 + 4), (0, 0, 0), 1)
        cv2.putText(img, f"{tick:g}", (x - 10, y1 + 18), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (x0, y0 - 10), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, y_label, (x0 - 48, y0 - 10), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    legend_w = 40 + 8 * max((len(c.label) for c in curves), default=0)
    cv2.rectangle(img, (x1 - legend_w - 10, y0 + 4), (x1 - 4, y0 + 10 + 16 * len(curves)),
                  (255, 255, 255), -1)
    for k, curve in enumerate(curves):
        colour = COLOURS[k % len(COLOURS)]
        points = px(time, curve.values)
        ok = np.isfinite(points).all(axis=1)
        runs = np.split(np.arange(len(points)), np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1)
        for run in runs:
            if len(run) and ok[run[0]]:
                pts = np.round(points[run] * 16).astype(np.int32)  # 4 bits of sub-pixel precision
                if curve.dotted:
                    for p in pts[::2]:
                        cv2.circle(img, tuple(int(c) for c in p), 40, colour, -1, cv2.LINE_AA, 4)
                else:
                    cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA, 4)
        ly = y0 + 16 + 16 * k
        cv2.line(img, (x1 - legend_w, ly - 4), (x1 - legend_w + 25, ly - 4), colour, 2, cv2.LINE_AA)
        cv2.putText(img, curve.label, (x1 - legend_w + 32, ly), _FONT, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)


def plot_panels(path: str | Path, time: np.ndarray, panels: Sequence[tuple[str, Sequence[Curve]]],
                y_label: str = "deg", width: int = 1000, panel_height: int = 260) -> Path:
    """Write a PNG with one panel per ``(title, curves)``, all over the same ``time`` (s)."""
    height = 30 + len(panels) * (panel_height + 50)
    img = np.full((height, width, 3), 255, np.uint8)
    for i, (title, curves) in enumerate(panels):
        top = 40 + i * (panel_height + 50)
        _panel(img, (64, top, width - 20, top + panel_height), np.asarray(time, float), curves,
               title, y_label)
    cv2.putText(img, "time (s)", (width // 2 - 30, height - 8), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path
