"""The offline model's training side (needs the train extra: torch, onnx): the network's export
against torch, a tiny training run that learns and reproduces, the fitted smoothers, the loss and
`mocapfilter train --model offline`. The runtime's tests (no torch) are in test_offline.py."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import TRAIN_SKIP

pytestmark = pytest.mark.train
torch = pytest.importorskip("torch", reason=TRAIN_SKIP)

from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.models.offline import CHANNELS_PER_ARM, ROW_OPEN, features, load_offline  # noqa: E402
from mocapfilter.models.training.offline import (  # noqa: E402
    OfflineConfig,
    OfflineNet,
    fit_smoothers,
    relative_loss,
    save_offline,
    to_onnx,
    train_offline,
)
from tests.test_offline import NAN, identity_fit, two_arms  # noqa: E402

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
