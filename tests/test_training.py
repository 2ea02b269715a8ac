"""Training (torch): a tiny run learns, exports exactly to ONNX and is reproducible from its seed."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import TRAIN_SKIP

torch = pytest.importorskip("torch", reason=TRAIN_SKIP)
pytestmark = pytest.mark.train

from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.models.training.data import load_takes  # noqa: E402
from mocapfilter.models.training.export import to_onnx  # noqa: E402
from mocapfilter.models.training.nets import MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet  # noqa: E402
from mocapfilter.models.training.scg import scg  # noqa: E402
from mocapfilter.models.training.train import (  # noqa: E402
    TrainConfig,
    fit_bridge_curve,
    fit_regression,
    fit_smoother,
    ridge,
    train_default,
    train_paper,
)
from mocapfilter.models.training.trainrun import QUICK, train_and_save  # noqa: E402
from mocapfilter.models.windows import BRIDGE_BINS, NEUTRAL_ANGLE, bridge_gaps, masked_windows  # noqa: E402

TINY = TrainConfig(**(QUICK | {"paper_gap_epochs": 40, "paper_noise_iterations": 40,
                               "default_epochs": 8, "batch": 128}))
# The recipe before issue 11 (one Gaussian jitter size, nothing measured): the defaults turned off.
CLASSIC = {"default_noise_spread": False, "default_despike": False, "default_jitter_input": False,
           "default_bank": 1, "default_bridge_levels": False, "default_smoother_seen": False,
           "default_noise_gate": False, "default_noise_bank": 0}


@pytest.fixture(scope="module")
def walks(request):
    from tests.conftest import CMU, need

    need(CMU)
    return load_takes(CMU, ["07"])[:4]


def test_paper_training_loss_falls(walks):
    _, _, log = train_paper(walks, TINY, progress=False)
    assert log["gap_loss"][-1] < 0.5 * log["gap_loss"][0]
    assert log["noise_loss"][-1] < log["noise_loss"][0]


def test_default_training_loss_falls(walks):
    _, _, log = train_default(walks, TINY, progress=False)
    assert log["gap_loss"][-1] < 0.8 * log["gap_loss"][0]


def _noise_bank(bank: int) -> ResidualNoiseNet:
    """A noise stage on a bank of linear filters (random weights, a random correction)."""
    torch.manual_seed(5)
    net = ResidualNoiseNet(jitter_input=True, bank=bank)
    with torch.no_grad():
        net.filter_w.copy_(torch.rand(bank, 9) / 9)
        net.filter_b.copy_(torch.arange(bank) * 0.5)
        net.body[-1].weight.normal_(0.0, 0.1)
    return net


@pytest.mark.parametrize("net, shape", [
    (PaperGapNet(), (64, 18)), (PaperNoiseNet(), (64, 9)),
    (MaskedGapNet(49, 32), (64, 49, 4)), (MaskedGapNet(49, 32, relative=False), (64, 49, 4)),
    (MaskedGapNet(49, 32, level=False), (64, 49, 4)),
    (MaskedGapNet(49, 32, level_gate=False), (64, 49, 4)), (ResidualNoiseNet(), (64, 9, 2)),
    (MaskedGapNet(47, 32, jitter_input=True), (64, 47, 4)),
    (ResidualNoiseNet(jitter_input=True), (64, 9, 2)), (_noise_bank(1), (64, 9, 2)),
    (_noise_bank(5), (64, 9, 2))])
def test_onnx_export_matches_torch(net, shape):
    import onnxruntime as ort

    torch.manual_seed(1)
    x = torch.rand(shape, dtype=torch.float64) * 150
    if len(shape) == 3 and shape[2] == 4:
        x[:, :, 2:] = (x[:, :, 2:] > 75).double()
    level = torch.exp(torch.rand((shape[0], 2), dtype=torch.float64) * 4 - 2)  # 0.14-7.4 deg
    session = ort.InferenceSession(to_onnx(net, {}).SerializeToString())
    uses_level = getattr(net, "uses_level", False)
    feeds = {"x": x.numpy()} | ({"level": level.numpy()} if uses_level else {})
    got = session.run(None, feeds)[0]
    want = (net.double()(x, level) if uses_level else net.double()(x)).detach().numpy()
    assert np.abs(got - want).max() <= 1e-5


def _with_bases(bank: int = 1, seen: bool = False) -> MaskedGapNet:
    """A gap stage with the seen bound and both fitted estimates (random weights)."""
    torch.manual_seed(2)
    net = MaskedGapNet(49, 32, 16, seen_bound=2.0, smoother=True, regression=True,
                       linear_bridges=True, jitter_input=bank > 1, bank=bank, smoother_seen=seen)
    with torch.no_grad():
        net.smoother_w.copy_(torch.rand(bank, 49) / 49)
        net.smoother_b.copy_(torch.arange(bank) + 1.5)
        net.regression_w.copy_(torch.randn(49) * 0.02)
        net.regression_b.fill_(30.0)
    return net.double()


def _gated_batch() -> torch.Tensor:
    """Rows with an arm seen at every tap, an arm out of view (NEUTRAL, nothing known), both out
    of view, an arm unseen but holding an old value, and ordinary gaps, mixed in one batch."""
    gen = torch.Generator().manual_seed(3)
    x = torch.rand((60, 49, 4), dtype=torch.float64, generator=gen) * 150
    x[:, :, 2:] = (x[:, :, 2:] > 75).double()
    x[0:10, :, 2] = 0.0  # left seen all window
    x[10:20, :, 0], x[10:20, :, 2] = NEUTRAL_ANGLE, 1.0  # left out of view
    x[20:25, :, :2], x[20:25, :, 2:] = NEUTRAL_ANGLE, 1.0  # both out of view
    x[25:30, :, 1], x[25:30, :, 3] = 47.0, 1.0  # right unseen, an old value held
    return x


@pytest.mark.parametrize("bank, seen", [(1, False), (5, False), (5, True)])
def test_onnx_export_of_the_seen_bound_and_fitted_estimates_matches_torch(bank, seen):
    """In one batch with every kind of row (a first export used Transpose + MatMul, which
    onnxruntime's optimiser turned into wrong values for exactly such batches); with a bank of
    smoothers blended by levels below, between and beyond the members'."""
    import onnxruntime as ort

    net, x = _with_bases(bank, seen), _gated_batch()
    level = torch.exp(torch.linspace(-2.5, 2.5, 2 * len(x), dtype=torch.float64)).reshape(-1, 2)
    session = ort.InferenceSession(to_onnx(net, {}).SerializeToString())

    def feeds(rows: slice) -> dict:
        return {"x": x[rows].numpy()} | ({"level": level[rows].numpy()} if bank > 1 else {})

    got = session.run(None, feeds(slice(None)))[0]
    want = net(x, level).detach().numpy()
    assert np.abs(got - want).max() <= 1e-9
    single = np.concatenate([session.run(None, feeds(slice(i, i + 1)))[0] for i in range(len(x))])
    assert np.abs(single - got).max() <= 1e-9


def test_fitted_estimates_replace_the_network_where_they_apply():
    net, x = _with_bases(), _gated_batch()
    y = net(x).detach().numpy()
    xs = x.numpy()
    smooth = xs[0:10, :, 0] @ net.smoother_w.numpy()[0] + float(net.smoother_b[0])
    assert np.allclose(y[0:10, 0], smooth, atol=1e-9)
    regress = xs[10:20, :, 1] @ net.regression_w.numpy() + float(net.regression_b)
    assert np.allclose(y[10:20, 0], regress, atol=1e-9)
    # both out of view, or only an old value held: no regression, the network's output
    plain = MaskedGapNet(49, 32, 16, seen_bound=2.0, linear_bridges=True).double()
    plain.load_state_dict(net.state_dict())
    want = plain(x).detach().numpy()
    assert np.allclose(y[20:30], want[20:30], atol=1e-9)
    seen = xs[30:, 32, 2:] == 0  # a seen centre moves at most 2 deg (unless a base applies)
    assert np.all(np.abs(y[30:] - xs[30:, 32, :2])[seen] <= 2.0 + 1e-9)
    bridged = (xs[30:, 32, 2:] == 1) & (xs[30:, 33:, 2:].min(axis=1) == 0)  # interpolated as it is
    assert bridged.any() and np.allclose(y[30:][bridged], xs[30:, 32, :2][bridged], atol=1e-9)


def test_ridge_recovers_a_linear_relation():
    gen = np.random.default_rng(0)
    x = gen.normal(size=(5000, 6)) * 10
    w = np.array([0.5, -0.2, 0.0, 0.1, 0.3, 0.3])
    got_w, got_b = ridge(x, x @ w + 7.0, 0.0)
    assert np.allclose(got_w, w) and abs(got_b - 7.0) < 1e-9


def test_fitted_smoother_and_regression_beat_the_naive_estimates(walks):
    """On held-out walking (07_04 after fitting on 07_01-03): the smoother beats the raw jittered
    value, the regression beats holding NEUTRAL_ANGLE for an arm never seen."""
    from mocapfilter.models.corruption import protocol_arm_missing, protocol_jitter

    cfg = TrainConfig(**(TINY.__dict__ | CLASSIC | {"max_frames_per_take": 0}))
    (w,), (b,) = fit_smoother(walks[:3], cfg)
    assert abs(w.sum() - 1.0) < 0.05  # a smoother keeps the level
    c = protocol_jitter(walks[3].elbows, walks[3].fps, np.random.default_rng(0))
    win = masked_windows(c.raw, cfg.default_past)
    full = win[:, :, 2].max(axis=1) == 0
    smoothed = win[full, :, 0] @ w + b
    raw_err = np.sqrt(np.mean((c.raw[full, 0] - c.clean[full, 0]) ** 2))
    assert np.sqrt(np.mean((smoothed - c.clean[full, 0]) ** 2)) < 0.85 * raw_err
    w, b = fit_regression(walks[:3], cfg)
    c = protocol_arm_missing(walks[3].elbows, walks[3].fps, np.random.default_rng(1))
    arm = int(np.isnan(c.raw[:, 1]).all())
    win = masked_windows(c.raw, cfg.default_past)
    guess = win[:, :, 1 - arm] @ w + b
    assert np.sqrt(np.mean((guess - c.clean[:, arm]) ** 2)) < \
        0.7 * np.sqrt(np.mean((NEUTRAL_ANGLE - c.clean[:, arm]) ** 2))


def test_the_regression_fitted_on_the_narrow_jitter_beats_the_one_fitted_on_the_spread():
    """An arm missing all take, estimated from the other arm (fitted on subject 07's walks,
    scored on subject 35's): the regression fitted on the narrow jitter is closer to the clean
    curve than the one fitted on the spread, at 0.59 deg and at 3 deg (sixth round: 7.71 against
    8.43 deg, fitted on four subjects)."""
    from dataclasses import replace

    from mocapfilter.models.corruption import Corruption, protocol_arm_missing
    from mocapfilter.models.training.train import stage_stream
    from tests.conftest import CMU, need

    takes = [t for t in load_takes(need(CMU), ["07", "35"]) if t.walking]
    cfg = TrainConfig(**(TINY.__dict__ | {"max_frames_per_take": 0}))
    assert cfg.default_noise_spread and cfg.default_regression_narrow
    fits = [fit_regression([t for t in takes if t.subject == "07"], c)
            for c in (cfg, replace(cfg, default_regression_narrow=False))]
    for sigma in (0.59, 3.0):
        errors = []
        for w, b in fits:
            se = 0.0
            for take in (t for t in takes if t.subject == "35"):
                c = protocol_arm_missing(take.elbows, take.fps, np.random.default_rng(0),
                                         noise=Corruption(jitter_sigma=sigma))
                arm = int(np.isnan(c.raw[:, 1]).all())
                win = masked_windows(stage_stream(c.raw, cfg)[0], cfg.default_past, 14)
                se += np.sum((win[:, :, 1 - arm] @ w + b - c.clean[:, arm]) ** 2)
            errors.append(se)
        assert errors[0] < 0.95 * errors[1], sigma


def test_a_bank_of_smoothers_follows_the_measured_level(walks):
    """Fitted on a spread of jitter, the bank blended by the measured level beats one smoother
    fitted on the old 0.59-deg jitter at 4 deg (on held-out 07_04, fitted on the other walks of
    07), and stays as good at 0.5."""
    from mocapfilter.models.corruption import Corruption, protocol_jitter
    from mocapfilter.models.training.nets import bank_weights
    from mocapfilter.models.training.train import stage_stream
    from tests.conftest import CMU

    others = [t for t in load_takes(CMU, ["07"]) if t.name != "07_04"]

    base = TINY.__dict__ | CLASSIC | {"max_frames_per_take": 0}
    one = TrainConfig(**base)
    bank = TrainConfig(**(base | {"default_noise_spread": True, "default_despike": True,
                                  "default_bank": 6}))
    (w1,), (b1,) = fit_smoother(others, one)
    wk, bk = fit_smoother(others, bank, draws=6)
    assert wk.shape == (6, 47) and np.allclose(wk.sum(axis=1), 1.0, atol=0.05)
    errors = {}
    for sigma in (0.5, 4.0):
        c = protocol_jitter(walks[3].elbows, walks[3].fps, np.random.default_rng(0),
                            noise=Corruption(jitter_sigma=sigma))
        win = masked_windows(c.raw, 32)
        full = win[:, :, 2].max(axis=1) == 0
        single = win[full, :, 0] @ w1 + b1
        stream, level = stage_stream(c.raw, bank)
        bwin = masked_windows(stream, 32, 14)
        bfull = bwin[:, :, 2].max(axis=1) == 0
        weights = bank_weights(torch.from_numpy(level[bfull, :1]), 6)[:, 0].numpy()
        blended = ((bwin[bfull, :, 0] @ wk.T + bk) * weights).sum(axis=1)
        errors[sigma] = (np.sqrt(np.mean((single - c.clean[full, 0]) ** 2)),
                         np.sqrt(np.mean((blended - c.clean[bfull, 0]) ** 2)))
    assert errors[4.0][1] < 0.9 * errors[4.0][0]  # (fitted at 4 deg alone: 1.80 against 2.02)
    assert errors[0.5][1] < 1.05 * errors[0.5][0]


def test_fitted_bridge_curve_fills_held_out_gaps_better_than_the_line():
    """Fitted on subject 07's walks, the curved bridge fills the bridged gaps of subject 35's walks
    under the paper's gaps closer to the clean curve than the straight bridge (both start from the
    clean output before the gap, so only the bridges' shape differs)."""
    from mocapfilter.models.corruption import protocol_paper_gaps
    from mocapfilter.models.inference import FLEXION_RANGE
    from tests.conftest import CMU, need

    takes = [t for t in load_takes(need(CMU), ["07", "35"]) if t.walking]
    curve = fit_bridge_curve([t for t in takes if t.subject == "07"],
                             TrainConfig(**CLASSIC), draws=2)
    assert len(curve) == len(BRIDGE_BINS) + 1 and all(0.0 <= d <= 1.0 for d in curve)
    assert curve[0] > 0.2  # short gaps: clearly bent
    errors = {"line": 0.0, "curve": 0.0}
    for seed in range(4):
        for take in (t for t in takes if t.subject == "35"):
            c = protocol_paper_gaps(take.elbows, take.fps, np.random.default_rng(seed))
            line = bridge_gaps(c.raw, c.clean, FLEXION_RANGE)
            bridged = line != c.clean
            errors["line"] += np.sum((line - c.clean)[bridged] ** 2)
            curved = bridge_gaps(c.raw, c.clean, FLEXION_RANGE, curve=curve)
            errors["curve"] += np.sum((curved - c.clean)[bridged] ** 2)
    assert errors["curve"] < 0.95 * errors["line"]


def test_same_seed_gives_the_same_model_files(walks, tmp_path):
    outputs = []
    for _ in range(2):
        gap, noise, _ = train_paper(walks, TINY, progress=False)
        outputs.append(to_onnx(gap, {}).SerializeToString() + to_onnx(noise, {}).SerializeToString())
    assert outputs[0] == outputs[1]
    gap, noise, _ = train_paper(walks, TrainConfig(**(TINY.__dict__ | {"seed": 1})), progress=False)
    assert to_onnx(gap, {}).SerializeToString() + to_onnx(noise, {}).SerializeToString() != outputs[0]


def test_train_command_writes_a_loadable_model_with_a_card(tmp_path):
    from tests.conftest import CMU, need

    data = tmp_path / "cmu"
    (data / "07").mkdir(parents=True)
    for name in ("07.asf", "07_01.amc", "07_02.amc"):
        (data / "07" / name).symlink_to(need(CMU) / "07" / name)
    (data / "index.csv").symlink_to(CMU / "index.csv")
    folder = train_and_save("default", data, tmp_path / "out" / "default", quick=True,
                            progress=False)
    model = load_model(folder)
    assert model.kind == "masked"
    card = (folder / "MODEL_CARD.md").read_text()
    assert "sha256" in card and "Seed: 0" in card and "07" in card
    cleaned = model.clean(np.full((50, 2), 30.0))
    assert cleaned.shape == (50, 2) and np.all(np.isfinite(cleaned))


def test_scaled_conjugate_gradient_solves_least_squares():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(40, 6, dtype=torch.float64, generator=gen)
    b = torch.randn(40, dtype=torch.float64, generator=gen)

    def fun(w):
        w = w.detach().requires_grad_(True)
        loss = ((a @ w - b) ** 2).mean()
        loss.backward()
        return float(loss.detach()), w.grad

    w, history = scg(fun, torch.zeros(6, dtype=torch.float64), 100)
    best = torch.linalg.lstsq(a, b.unsqueeze(1)).solution.squeeze(1)
    assert history[-1] <= float(((a @ best - b) ** 2).mean()) + 1e-9


def test_bridge_curve_factors_per_jitter_level(walks):
    """With factors per level, one per gap length and level bin, all in 0..1; without, the
    fit per gap length alone."""
    from mocapfilter.models.windows import curve_sizes

    base = TINY.__dict__ | {"default_noise_spread": True, "default_despike": True,
                            "default_jitter_input": True, "default_bridge_levels": False}
    plain = fit_bridge_curve(walks, TrainConfig(**base), draws=2)
    levels = fit_bridge_curve(walks, TrainConfig(**(base | {"default_bridge_levels": True})), draws=2)
    assert (len(plain), len(levels)) == curve_sizes()
    assert all(0.0 <= d <= 1.0 for d in plain + levels)


def test_bridge_curve_fit_without_shrinkage_leaves_an_empty_bin_straight(walks):
    """No gap of a length bin in the training data: its factor is 0 (the line), never NaN, also
    with the shrinkage off."""
    cfg = TrainConfig(**(TINY.__dict__ | {"default_bridge_prior": 0, "default_occlusion": 0.0,
                                          "default_arm_missing": 0.0}))
    curve = fit_bridge_curve(walks[:1], cfg, draws=1)
    assert all(0.0 <= d <= 1.0 for d in curve)
    assert curve[-1] == 0.0  # no gap over 25 frames in one short walk without occlusions


def test_the_shipped_default_is_the_noise_adaptive_default_recipe():
    """models/trained/default is what `mocapfilter train --model default` makes today (its
    recorded configuration is TrainConfig's defaults), and it measures the levels, rejects spikes
    and gates its noise stage, as the recipe says; its card says so too."""
    import json

    from mocapfilter.models.inference import MODELS_DIR
    from mocapfilter.models.training.train import config_dict, delay
    from mocapfilter.models.training.trainrun import train_config
    from mocapfilter.models.windows import LATENCY, NOISE_HALF

    folder = MODELS_DIR / "default"
    record = json.loads((folder / "training.json").read_text())
    cfg = train_config(0)
    assert record["config"] == config_dict(cfg)
    model = load_model(folder)
    assert model.despike == cfg.default_despike and model.noise_gate == cfg.default_noise_gate
    assert model.measures and model.gap.takes_level and model.noise.takes_level
    assert model.delay + model.lookahead + NOISE_HALF == LATENCY and model.delay == delay(cfg) == 2
    card = (folder / "MODEL_CARD.md").read_text()
    assert "bank of 6 smoothers" in card and "Outlier spikes are rejected" in card
    assert "2 for despiking, 14 lookahead + 4 for the noise stage" in card


def test_the_card_names_only_the_options_a_model_has(tmp_path):
    from mocapfilter.models.training.card import description

    adaptive = description("default", {"default_despike": True, "default_bank": 6,
                                        "default_noise_bank": 0, "default_noise_gate": False})
    assert "Outlier spikes" in adaptive and "bank of 6 smoothers" in adaptive
    assert "noise stage cleans only" not in adaptive and "linear filters" not in adaptive
    classic = description("default", {"default_despike": False, "default_bank": 1})
    assert "Outlier" not in classic and "bank of" not in classic
    assert description("paper", {"default_despike": True}).startswith("The source paper's")


@pytest.mark.parametrize("net, shape", [(MaskedGapNet(47, 32, jitter_input=True, bank=6), (8, 47, 4)),
                                        (ResidualNoiseNet(jitter_input=True, bank=6), (8, 9, 2))])
def test_a_level_of_zero_gives_finite_outputs_in_torch_and_onnx_alike(net, shape):
    """A sample-exact constant stretch measures a level of 0: the networks floor it
    (nets.LEVEL_FLOOR) instead of taking ln(0) and giving NaN for every output."""
    import onnxruntime as ort

    net = net.double()
    x = torch.full(shape, 30.0, dtype=torch.float64)
    if shape[-1] == 4:
        x[:, :, 2:] = 0.0
    level = torch.zeros((shape[0], 2), dtype=torch.float64)
    level[::2, 1] = 1.5
    want = net(x, level).detach().numpy()
    got = ort.InferenceSession(to_onnx(net, {}).SerializeToString()).run(
        None, {"x": x.numpy(), "level": level.numpy()})[0]
    assert np.all(np.isfinite(want)) and np.abs(got - want).max() <= 1e-9
