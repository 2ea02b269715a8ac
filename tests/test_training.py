"""Training (torch): a tiny run learns, exports exactly to ONNX and is reproducible from its seed."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")

from models.data import load_takes  # noqa: E402
from models.export import to_onnx  # noqa: E402
from models.inference import load_model  # noqa: E402
from models.nets import MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet  # noqa: E402
from models.scg import scg  # noqa: E402
from models.train import TrainConfig, train_default, train_paper  # noqa: E402
from models.trainrun import QUICK, train_and_save  # noqa: E402

TINY = TrainConfig(**(QUICK | {"paper_gap_epochs": 40, "paper_noise_iterations": 40,
                               "default_epochs": 3}))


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
    assert log["gap_loss"][-1] < log["gap_loss"][0]


@pytest.mark.parametrize("net, shape", [
    (PaperGapNet(), (64, 18)), (PaperNoiseNet(), (64, 9)),
    (MaskedGapNet(49, 32), (64, 49, 4)), (ResidualNoiseNet(), (64, 9, 2))])
def test_onnx_export_matches_torch(net, shape):
    import onnxruntime as ort

    torch.manual_seed(1)
    x = torch.rand(shape, dtype=torch.float64) * 150
    if len(shape) == 3 and shape[2] == 4:
        x[:, :, 2:] = (x[:, :, 2:] > 75).double()
    session = ort.InferenceSession(to_onnx(net, {}).SerializeToString())
    got = session.run(None, {"x": x.numpy()})[0]
    want = net.double()(x).detach().numpy()
    assert np.abs(got - want).max() <= 1e-5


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
        return float(loss), w.grad

    w, history = scg(fun, torch.zeros(6, dtype=torch.float64), 100)
    best = torch.linalg.lstsq(a, b.unsqueeze(1)).solution.squeeze(1)
    assert history[-1] <= float(((a @ best - b) ** 2).mean()) + 1e-9
