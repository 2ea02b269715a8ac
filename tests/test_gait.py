"""The parametric sample walk (skeleton.gait) and the bundled file made from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.angles import elbows_from_amc
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.bvh import elbows_from_bvh, forward_kinematics_bvh, read_bvh
from mocapfilter.skeleton.gait import GAIT_COEFFICIENTS, main, walk_bvh
from tests.conftest import CMU, need

SAMPLE = Path(__file__).resolve().parents[1] / "skeleton" / "data" / "sample_walk.bvh"
WALKS = {"07": [f"07_{k:02d}" for k in range(1, 13)], "35": ["35_01", "35_10"]}


@pytest.fixture(scope="module")
def sample():
    return read_bvh(SAMPLE)


@pytest.fixture(scope="module")
def elbows(sample):
    return elbows_from_bvh(sample)


def assert_same(a, b) -> None:
    assert list(a.joints) == list(b.joints)
    for name, joint in a.joints.items():
        other = b.joints[name]
        assert (joint.parent, joint.channels, joint.children) == \
            (other.parent, other.channels, other.children), name
        np.testing.assert_allclose(joint.offset, other.offset, rtol=0, atol=1e-9)
        assert (joint.end_site is None) == (other.end_site is None), name
        if joint.end_site is not None:
            np.testing.assert_allclose(joint.end_site, other.end_site, rtol=0, atol=1e-9)
    assert a.frame_time == pytest.approx(b.frame_time, abs=1e-12)
    assert a.motion.shape == b.motion.shape
    np.testing.assert_allclose(a.motion, b.motion, rtol=0, atol=1e-9)


def test_bundled_sample_is_what_walk_bvh_generates_now(sample):
    """A stale file (the model changed, the file was not regenerated) fails here:
    regenerate with ``python -m skeleton.gait --write skeleton/data/sample_walk.bvh``."""
    assert len(sample) == 300 and sample.fps == pytest.approx(30.0)
    assert SAMPLE.stat().st_size < 200_000
    assert_same(sample, walk_bvh())


def test_the_write_entry_point_writes_that_walk(tmp_path):
    out = tmp_path / "walk.bvh"
    assert main(["--write", str(out), "--seconds", "2"]) == 0
    assert_same(read_bvh(out), walk_bvh(seconds=2.0))


def test_seed_and_variation_change_the_walk_but_not_its_size():
    base = walk_bvh(seconds=3.0)
    assert not np.allclose(base.motion, walk_bvh(seconds=3.0, seed=1).motion)
    assert not np.allclose(base.motion, walk_bvh(seconds=3.0, variation=0.0).motion)
    assert walk_bvh(seconds=3.0, fps=60.0).motion.shape == (180, base.motion.shape[1])


def test_elbows_are_a_walking_curve(elbows):
    for side in ("left", "right"):
        angle = elbows[side]
        assert np.all(np.isfinite(angle)), side
        assert angle.min() >= 0.0 and angle.max() <= 90.0, side
        assert 10.0 <= angle.mean() <= 50.0, side
        assert np.ptp(angle) > 15.0, side  # it swings, not a held pose


def autocorrelation_period(x: np.ndarray, fps: float) -> float:
    """Lag (s) in 0.6..1.8 s with the highest Pearson self-correlation."""
    lags = np.arange(int(0.6 * fps), int(1.8 * fps) + 1)
    r = [np.corrcoef(x[:-lag], x[lag:])[0, 1] for lag in lags]
    return float(lags[int(np.argmax(r))] / fps)


def test_elbows_swing_at_the_fitted_gait_period(sample, elbows):
    for side in ("left", "right"):
        period = autocorrelation_period(elbows[side], sample.fps)
        assert period == pytest.approx(GAIT_COEFFICIENTS.period, rel=0.1), side


def test_arms_swing_in_anti_phase(sample):
    """Humerus swing: the elbow's forward (Z) position relative to the shoulder."""
    p = forward_kinematics_bvh(sample)
    swing = {s: p[f"{s}radius"][:, 2] - p[f"{s}humerus"][:, 2] for s in "lr"}
    assert np.ptp(swing["l"]) > 10.0 and np.ptp(swing["r"]) > 10.0  # cm
    assert np.corrcoef(swing["l"], swing["r"])[0, 1] < -0.5
    # ... and each arm against the leg of its side, as people walk
    ankle = p["lfoot"][:, 2] - p["root"][:, 2]
    assert np.corrcoef(swing["l"], ankle)[0, 1] < -0.5


def test_model_elbows_match_the_cmu_walks():
    """Mean and p5..p95 range of each elbow, averaged over the walks the model was fitted to."""
    cmu = need(CMU)
    data: dict[str, list[tuple[float, float]]] = {"left": [], "right": []}
    for subject, trials in WALKS.items():
        skeleton = read_asf(cmu / subject / f"{subject}.asf")
        for trial in trials:
            angles = elbows_from_amc(read_amc(cmu / subject / f"{trial}.amc", skeleton), skeleton)
            for side, angle in angles.items():
                data[side].append((angle.mean(), np.subtract(*np.percentile(angle, [95, 5]))))
    model = elbows_from_bvh(walk_bvh())
    for side, rows in data.items():
        mean, spread = np.mean(rows, axis=0)
        angle = model[side]
        assert angle.mean() == pytest.approx(mean, abs=3.0), side
        assert np.subtract(*np.percentile(angle, [95, 5])) == pytest.approx(spread, abs=5.0), side
