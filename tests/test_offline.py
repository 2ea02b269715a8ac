"""The whole-take offline model: its classical parts, the network's export and chunking, a tiny
training run, and the shipped model on real CMU takes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocapfilter.models.corruption import protocol_occlusion
from mocapfilter.models.inference import ModelError, load_model
from mocapfilter.models.offline import (
    BRIDGE_NOISE_BINS,
    CHANNELS,
    CHANNELS_PER_ARM,
    ROW_OPEN,
    SMOOTHER_HALF,
    Fitted,
    adaptive_smooth,
    bridged,
    cycle_length,
    features,
    half_cycle_copy,
    load_offline,
    noise_level,
    outliers,
    seen_distance,
    template_fill,
)
from mocapfilter.models.windows import BRIDGE_BINS

NAN = np.nan


def swing(n: int, period: float = 36.0, phase: float = 0.0) -> np.ndarray:
    """A walking-like elbow: a swing around 35 deg with a harmonic."""
    t = np.arange(n) * 2 * np.pi / period + phase
    return 35 + 15 * np.sin(t) + 4 * np.sin(2 * t + 0.7)


def two_arms(n: int, period: float = 36.0) -> np.ndarray:
    return np.column_stack([swing(n, period), swing(n, period, np.pi)])  # antiphase, as in walking


def identity_fit() -> Fitted:
    taps = np.zeros((2, 2 * SMOOTHER_HALF + 1))
    taps[:, SMOOTHER_HALF] = 1.0
    return Fitted((0.5, 2.0), taps, np.zeros((len(BRIDGE_NOISE_BINS) + 1, len(BRIDGE_BINS) + 1)))


# ---------------------------------------------------------------- classical parts

def test_seen_distance():
    seen = np.array([False, True, False, False, False, True, False])
    np.testing.assert_array_equal(seen_distance(seen), [1, 0, 1, 2, 1, 0, 1])


def test_noise_level_measures_the_jitter_and_follows_a_change():
    rng = np.random.default_rng(0)
    n = 1200
    sigma = np.where(np.arange(n) < 600, 0.5, 3.0)
    x = swing(n) + rng.normal(0, 1, n) * sigma
    level = noise_level(x, np.ones(n, bool))
    assert 0.4 < np.median(level[:500]) < 0.6
    assert 2.6 < np.median(level[700:]) < 3.4
    assert level[600 + 60] > 2.0  # within 2 s of the change


def test_noise_level_without_enough_samples_is_the_default():
    x = np.full(20, NAN)
    x[::3] = 30.0
    assert np.all(noise_level(x, np.isfinite(x)) == 1.0)


def test_outliers_are_the_spikes_not_the_motion():
    rng = np.random.default_rng(3)
    x = swing(300) + rng.normal(0, 0.5, 300)
    spikes = np.zeros(300, bool)
    spikes[[40, 41, 150, 222]] = True
    x[spikes] += np.array([25.0, -20.0, 12.0, -30.0])
    seen = np.ones(300, bool)
    seen[100:120] = False  # a gap: its edges have fewer neighbours
    found = outliers(x, seen, np.full(300, 0.5))
    assert np.array_equal(found, spikes)


def test_cycle_length_and_the_half_cycle_copy():
    x = two_arms(300)
    period, strength = cycle_length(x[:, 0], np.ones(300, bool))
    assert period == 36 and strength > 0.9
    copy = half_cycle_copy(x[:, 0], period)
    assert np.abs(copy[20:-20] - x[20:-20, 1]).max() < 1e-9  # antiphase: half a cycle away
    assert cycle_length(np.random.default_rng(0).normal(0, 1, 300), np.ones(300, bool))[1] < 0.3


def test_template_fill_recovers_a_gap_from_the_neighbouring_cycle():
    x = swing(200)
    seen = np.ones(200, bool)
    seen[80:110] = False  # a 1-s occlusion
    interp = np.where(seen, x, np.interp(np.arange(200), np.flatnonzero(seen), x[seen]))
    lags = np.array([lag for lag in range(-60, 61) if abs(lag) >= 6])
    fill, resid = template_fill(interp, seen, interp, seen, lags)
    assert np.isnan(fill[seen]).all() and np.isfinite(fill[~seen]).all()
    assert np.abs(fill[~seen] - x[~seen]).max() < 0.5  # the same phase one cycle away
    assert np.abs(interp[~seen] - x[~seen]).max() > 10  # a straight line is far off
    assert resid[85] < 0.1


def test_template_fill_from_the_other_arm():
    x = two_arms(200)
    seen = np.ones((200, 2), bool)
    seen[60:100, 0] = False
    interp0 = np.where(seen[:, 0], x[:, 0], 0.0)
    interp0[~seen[:, 0]] = np.interp(np.flatnonzero(~seen[:, 0]), np.flatnonzero(seen[:, 0]),
                                     x[seen[:, 0], 0])
    fill, _ = template_fill(interp0, seen[:, 0], x[:, 1], seen[:, 1], np.arange(-60, 61))
    assert np.abs(fill[60:100] - x[60:100, 0]).max() < 0.5


def test_adaptive_smooth_and_the_bridges():
    x = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    seen = np.array([True, True, False, True, True])
    out = adaptive_smooth(np.where(seen, x, 3.0), seen, np.ones(5), identity_fit())
    np.testing.assert_allclose(out, [1.0, 2.0, NAN, 4.0, 10.0])  # an identity bank keeps samples
    np.testing.assert_allclose(bridged(out, (0.0,) * 4), [1.0, 2.0, 3.0, 4.0, 10.0])  # a line
    curve = np.array([0.0, 1.0, 4.0, NAN, NAN, NAN, 36.0, 49.0, 64.0])  # t^2: the slopes bend it
    filled = bridged(curve, (1.0,) * 4)
    assert np.abs(filled[3:6] - np.array([9.0, 16.0, 25.0])).max() <= 2.0  # the line: 4 off
    assert np.abs(bridged(curve, (0.0,) * 4)[3:6] - np.array([9.0, 16.0, 25.0])).max() > 3.0


def test_fitted_parts_round_trip_and_reject_bad_values():
    fit = identity_fit()
    back = Fitted.from_json(fit.to_json())
    assert back.sigmas == fit.sigmas and np.array_equal(back.filters, fit.filters)
    assert np.array_equal(back.bridge, fit.bridge)
    good = json.loads(fit.to_json())
    with pytest.raises(ValueError, match="increasing levels"):
        Fitted.from_json(json.dumps(good | {"sigmas": [2.0, 1.0]}))
    with pytest.raises(ValueError, match="damping factors in 0..1"):
        Fitted.from_json(json.dumps(good | {"bridge": (np.array(good["bridge"]) + 2).tolist()}))


def test_features_layout_and_an_unseen_arm():
    x = two_arms(300)
    x[:, 1] = NAN
    f = features(x, identity_fit())
    assert f.x.shape == (CHANNELS, 300) and f.x.dtype == np.float32 and np.isfinite(f.x).all()
    right = f.x[CHANNELS_PER_ARM:2 * CHANNELS_PER_ARM]
    assert np.all(right[1] == 1.0)  # missing all take
    np.testing.assert_allclose(f.base[20:-20, 1], swing(300, phase=np.pi)[20:-20], atol=1e-9)
    assert np.all(f.x[-1] == 1.0)
    none = features(np.full((10, 2), NAN), identity_fit())
    assert not none.usable


# ---------------------------------------------------------------- network, export, training

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")

from mocapfilter.models.training.offline import (  # noqa: E402
    OfflineConfig,
    OfflineNet,
    fit_smoothers,
    relative_loss,
    save_offline,
    to_onnx,
    train_offline,
)

TINY = OfflineConfig(hidden=8, dilations=(1, 2, 4, 8), draws=1, epochs=6, steps_per_epoch=12,
                     crop=96, batch=4, lr=5e-3, max_frames_per_take=300)


def test_onnx_matches_torch_and_chunking_changes_nothing(tmp_path):
    torch.manual_seed(0)
    net = OfflineNet(16, (1, 2, 4, 8, 16))
    with torch.no_grad():  # the output layer starts at zero: give it weights
        net.out.weight.normal_(0.0, 0.3)
        net.out.bias.normal_(0.0, 0.3)
    save_offline(net, identity_fit(), tmp_path)
    model = load_offline(tmp_path)
    assert model.reach == 31
    rng = np.random.default_rng(1)
    raw = two_arms(3000) + rng.normal(0, 1, (3000, 2))
    raw[rng.uniform(size=raw.shape) < 0.3] = NAN
    x = features(raw, model.fitted).x
    whole = model.session.run(None, {"x": x[None]})[0][0].T
    with torch.no_grad():
        want = net(torch.from_numpy(x[None]))[0].numpy().T
    assert np.abs(want).max() > 1.0 and np.abs(whole - want).max() <= 1e-5
    assert np.all(whole[x[[ROW_OPEN, CHANNELS_PER_ARM + ROW_OPEN]].T == 0] == 0.0)  # elsewhere: the base
    for chunk in (1000, 333, 40):
        model.chunk = chunk
        assert np.array_equal(model.corrections(x), whole)  # bit for bit


def test_relative_loss_weighs_every_crop_alike():
    target = torch.tensor([[[0.1, 0.1, 5.0, 5.0]], [[0.0, 0.2, 0.0, 0.2]]])
    mask = torch.tensor([[[0.0, 0.0, 1.0, 1.0]], [[0.0, 1.0, 0.0, 1.0]]])
    zero = torch.zeros_like(target)
    assert float(relative_loss(zero, target, mask)) == pytest.approx(1.0, rel=1e-2)
    half = relative_loss(0.5 * target, target, mask)  # both crops a quarter, however large
    assert float(half) == pytest.approx(0.25, rel=1e-2)
    assert float(relative_loss(target, target, mask)) == 0.0


@pytest.fixture(scope="module")
def walks():
    from mocapfilter.models.training.data import load_takes
    from tests.conftest import CMU, need

    need(CMU)
    return load_takes(CMU, ["07"])[:4]


def test_fitted_smoothers_sum_to_one_and_smooth_more_at_higher_levels(walks):
    filters = fit_smoothers(walks, OfflineConfig(), np.random.default_rng(0))
    np.testing.assert_allclose(filters.sum(axis=1), 1.0)
    gain = (filters ** 2).sum(axis=1)  # the share of white jitter each one lets through
    assert np.all(np.diff(gain) < 0) and gain[0] < 1.0


def test_tiny_training_learns_exports_and_reproduces(walks, tmp_path):
    net, fit, log = train_offline(walks, TINY, progress=False)
    assert log["relative_loss"][-1] < log["relative_loss"][0]
    again, _, log2 = train_offline(walks, TINY, progress=False)
    assert log2["relative_loss"] == log["relative_loss"]
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(),
                                                  again.state_dict().values(), strict=True))
    assert to_onnx(net, fit, {}).SerializeToString() == to_onnx(again, fit, {}).SerializeToString()


# ---------------------------------------------------------------- the shipped model

def test_shipped_model_loads_through_load_model_and_handles_edge_cases():
    model = load_model("offline")
    assert model.clean(np.zeros((0, 2))).shape == (0, 2)
    assert np.isnan(model.clean(np.full((50, 2), NAN))).all()  # nothing to estimate from
    one = model.clean(np.array([[30.0, NAN]]))
    assert one.shape == (1, 2) and np.isfinite(one).all()
    x = two_arms(400)
    x[:, 0] = NAN
    out = model.clean(x)
    assert np.isfinite(out).all()  # an arm never seen: estimated from the other arm
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        model.clean(np.zeros((5, 3)))


def test_a_model_file_without_metadata_is_a_clear_error(tmp_path):
    import onnx

    torch.manual_seed(0)
    proto = to_onnx(OfflineNet(4, (1,)), identity_fit(), {})
    del proto.metadata_props[:]
    onnx.save(proto, tmp_path / "offline.onnx")
    with pytest.raises(ModelError, match="offline.onnx"):
        load_model(tmp_path)
    with pytest.raises(ModelError, match="does not exist"):
        load_offline(tmp_path / "nowhere")


def test_shipped_model_fills_an_occlusion_better_than_a_straight_line(walks):
    from mocapfilter.models.training.baselines import linear_interpolation

    model = load_model("offline")
    errors = {"offline": [], "linear": []}
    for seed, take in enumerate(walks):
        c = protocol_occlusion(take.elbows, take.fps, np.random.default_rng(seed))
        for name, out in (("offline", model.clean(c.raw)), ("linear", linear_interpolation(c.raw))):
            errors[name].append((out - c.clean)[c.missing])
    rmse = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errors.items()}
    assert rmse["offline"] < 0.8 * rmse["linear"], rmse


def test_train_command_writes_a_loadable_offline_model_with_a_card(tmp_path):
    from mocapfilter.models.training.trainrun import train_and_save
    from tests.conftest import CMU, need

    data = tmp_path / "cmu"
    (data / "07").mkdir(parents=True)
    for name in ("07.asf", "07_01.amc", "07_02.amc"):
        (data / "07" / name).symlink_to(need(CMU) / "07" / name)
    (data / "index.csv").symlink_to(CMU / "index.csv")
    folder = train_and_save("offline", data, tmp_path / "out" / "offline", quick=True, progress=False)
    model = load_model(folder)
    card = (folder / "MODEL_CARD.md").read_text()
    assert "sha256" in card and "Seed: 0" in card and "07" in card
    cleaned = model.clean(two_arms(120))
    assert cleaned.shape == (120, 2) and np.isfinite(cleaned).all()
