"""Measure the per-frame jitter of real Kinect v2 elbow angles: the source of DEFAULT_JITTER_SIGMA.

    .venv/bin/python bench/measure_kinect_jitter.py [--kinect ../shared/data/kinect/labanotation]

Why: the corruption model (models/corruption.py) adds Gaussian jitter to clean CMU curves; its default
size should be what a cheap markerless camera really produces, not a guess. For each file and arm:
the elbow angle on frames where shoulder, elbow and wrist are all *tracked* (state 2), the residual
around a 9-frame quadratic Savitzky-Golay smooth (only windows whose 9 samples are all valid), a
robust std of it (1.4826 x MAD), divided by sqrt(1 - h0) because the smoother itself absorbs part of
white noise (h0 = 59/231, the SG centre weight). The residual also holds real motion the quadratic
cannot follow, so the figure is an upper-leaning estimate of the sensor jitter.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.skeleton.angles import flexion_from_positions  # noqa: E402

WINDOW = 9
ARMS = {"left": (4, 5, 6), "right": (8, 9, 10)}  # Kinect v2 joints: shoulder, elbow, wrist
TRACKED = 2


def sg_weights(window: int = WINDOW, order: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing weights for the centre sample: row 0 of the least-squares pinv."""
    x = np.arange(window) - window // 2
    design = np.vander(x, order + 1, increasing=True)
    return np.linalg.pinv(design)[0]


def read_positions_states(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, positions (n, 25, 3), states (n, 25)); uses skeleton.kinect when it exists."""
    try:
        from mocapfilter.skeleton.kinect import read_kinect_csv
    except ImportError:
        read_kinect_csv = None
    if read_kinect_csv is not None:
        rec = read_kinect_csv(path)
        return np.asarray(rec.time), np.asarray(rec.positions), np.asarray(rec.states)
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        fields = [f for f in line.strip().split(",") if f.strip()]
        if fields:
            rows.append([float(f) for f in fields])
    data = np.array(rows)
    joints = data[:, 1:].reshape(len(data), 25, 4)
    return data[:, 0], joints[:, :, :3], joints[:, :, 3].astype(int)


def residuals(angle: np.ndarray) -> np.ndarray:
    """Residuals y - SG(y) at every centre whose full 9-sample window is valid (finite)."""
    if len(angle) < WINDOW:
        return np.zeros(0)
    windows = np.lib.stride_tricks.sliding_window_view(angle, WINDOW)
    ok = np.all(np.isfinite(windows), axis=1)
    smooth = windows[ok] @ sg_weights()
    return windows[ok, WINDOW // 2] - smooth


def robust_sigma(res: np.ndarray) -> float:
    """White-noise sigma from SG residuals: MAD std, corrected by 1/sqrt(1 - h0)."""
    if len(res) == 0:
        return float("nan")
    mad_std = 1.4826 * np.median(np.abs(res - np.median(res)))
    return float(mad_std / np.sqrt(1.0 - sg_weights()[WINDOW // 2]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinect", type=Path,
                        default=ROOT.parent / "shared" / "data" / "kinect" / "labanotation")
    args = parser.parse_args()
    files = sorted(args.kinect.glob("*.csv"))
    if not files:
        print(f"no Kinect CSV files in {args.kinect}", file=sys.stderr)
        return 1
    h0 = sg_weights()[WINDOW // 2]
    assert abs(h0 - 59 / 231) < 1e-12
    print(f"{'file':<28}{'arm':<7}{'frames':>7}{'tracked':>8}{'windows':>8}{'fps':>6}"
          f"{'raw std':>9}{'sigma':>8}")
    sigmas, plain_stds = [], []
    for path in files:
        time, positions, states = read_positions_states(path)
        step = np.median(np.diff(time))
        # timestamps: whatever the unit, ~33 ms per frame; pick the unit that gives ~30 fps
        unit = 10 ** np.round(np.log10(step / (1 / 30)))
        fps = 1.0 / (step / unit)
        for arm, (s, e, w) in ARMS.items():
            angle = flexion_from_positions(positions[:, s], positions[:, e], positions[:, w])
            tracked = np.all(states[:, [s, e, w]] == TRACKED, axis=1)
            angle = np.where(tracked, angle, np.nan)
            res = residuals(angle)
            sigma = robust_sigma(res)
            raw = float(np.std(res) / np.sqrt(1 - h0)) if len(res) else float("nan")
            sigmas.append(sigma)
            plain_stds.append(raw)
            print(f"{path.name:<28}{arm:<7}{len(angle):>7}{int(tracked.sum()):>8}{len(res):>8}"
                  f"{fps:>6.1f}{raw:>9.3f}{sigma:>8.3f}")
    values = np.array([v for v in sigmas if np.isfinite(v)])
    plain = np.array([v for v in plain_stds if np.isfinite(v)])
    print("\nsigma = 1.4826 * MAD(residual) / sqrt(1 - 59/231), per file and arm (deg); "
          "'raw std' is the plain std, same correction")
    print(f"min {values.min():.3f}  median {np.median(values):.3f}  max {values.max():.3f} "
          f"over {len(values)} file-arm curves")
    print(f"(plain std instead of MAD: median {np.median(plain):.3f}; the gap is heavy tails: "
          "spikes and fast motion)")
    print(f"chosen DEFAULT_JITTER_SIGMA = median over file-arm curves = {np.median(values):.2f} deg")
    print("note: the residual includes real motion a 9-frame quadratic cannot follow (fast "
          "gestures), so this leans high; the shared README quotes 0.2-3.5 deg residual.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
