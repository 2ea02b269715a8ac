"""Training of the whole-take offline model (torch): data, network, training, ONNX export.

The data: every CMU take, corrupted many times with a spread of real-sensor noise (jitter of
0.2-6 deg log-uniform, Student-t tails, outlier spikes, a slow wobble, a level changing within the
take), the paper's gaps, one-arm occlusions of 0.5-3 s and an arm missing all take, each at a
random motion speed and swing size; the input channels are
:func:`mocapfilter.models.offline.features` of the corrupted take, the target the clean curve.
Left/right mirrored copies (the channels of the two arms swapped) teach it to treat both arms
alike.

Before the network, the classical parts are fitted in closed form (:func:`fit_classical`): the
bank of smoothers, one per jitter level, and the curved bridges' damping per noise level and gap
length. The network: a non-causal stack of dilated 1-D convolutions (residual blocks, ReLU) whose
output corrects the base curve where a sample is missing and no template fill exists; its
receptive field (``reach`` frames each way) is several seconds. Trained with Adam on random crops,
the loss relative to the base curve's error, seeded.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from mocapfilter.models.corruption import PAPER_FPS, Corruption, corrupt, source_start_prob
from mocapfilter.models.offline import (
    BRIDGE_NOISE_BINS,
    CHANNELS,
    CHANNELS_PER_ARM,
    CHUNK,
    DIFF_SCALE,
    ONNX_FILE,
    ROW_OPEN,
    SMOOTHER_HALF,
    SMOOTHER_SIGMAS,
    Fitted,
    adaptive_smooth,
    features,
    interpolate,
    noise_level,
)
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.package import sha256
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.train import draws_per_subject
from mocapfilter.models.windows import BRIDGE_BINS, bridge_curve_terms
from mocapfilter.skeleton.resample import PIPELINE_FPS

# The card's last steps (the runtime's, models/offline.py blended, never_seen_mean, cycle_filled;
# written into the shipped card too)
STEP_SIX = ("6. At every sample the live `default` model's despiking keeps, the output moves "
            "toward the live model's Kalman estimate (their errors are partly independent), by a "
            "share rising from 0 at 0.5 deg of jitter to a half at 1 deg; a fill between seen "
            "samples moves by their shifts, interpolated, so it stays joined to them; an arm never "
            "seen is the mean of this model's fill and the live model's (docs/offline_model.md, "
            "\"Seen samples\").")
STEP_SEVEN = ("7. A missing sample of an arm whose cleaned curve repeats (periodicity >= 0.4) moves"
              " 0.8 of the way to the weighted mean of that arm's cleaned seen samples within 3 "
              "frames of the points one and two cycles before and after it (the cycle to a fraction"
              " of a frame; nearer points and the nearer cycle weighing more), where there are any,"
              " less within 8 frames of a seen sample: single samples, so it serves walks with most"
              " samples missing, where the templates cannot (docs/offline_model.md, \"Whole cycles "
              "away\").")

OPSET = 17


@dataclass(frozen=True)
class OfflineConfig:
    """Every knob of an offline training run; saved in training.json and the model card."""

    seed: int = 0
    hidden: int = 32  # channels of the convolution stack
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 1, 2, 4)  # one residual block each
    draws: int = 4  # corruptions of the largest subject's takes (smaller subjects get more)
    epochs: int = 16
    crop: int = 384  # frames per training crop
    batch: int = 16  # crops per step
    steps_per_epoch: int = 200
    lr: float = 2e-3
    sigma_range: tuple[float, float] = (0.2, 6.0)  # deg: jitter, log-uniform
    heavy_tails: float = 0.35  # share of draws with Student-t jitter (3-6 degrees of freedom)
    spikes: float = 0.3  # ... with outlier spikes
    wobble: float = 0.25  # ... with a slow wobble
    level_change: float = 0.3  # ... with the jitter level changing within the take
    paper_gaps: float = 0.3  # ... with the paper's gaps at full strength (78 % missing)
    some_gaps: float = 0.3  # ... with a random lighter mix of the paper's gaps
    occlusion: float = 0.35  # ... with one arm hidden for 0.5-3 s (one to three times)
    arm_missing: float = 0.12  # ... with one arm missing all take
    speed_range: tuple[float, float] = (0.6, 1.8)  # motion-speed augmentation, log-uniform
    swing_range: tuple[float, float] = (0.6, 2.0)  # swing-size augmentation (around the take's
    # mean), log-uniform: the walks of one subject swing 4 deg, of another 15
    offset_deg: float = 4.0  # std of a random offset per arm (arms at other levels)
    walk_weight: float = 3.0  # extra factor on the draws of walking takes
    max_frames_per_take: int = 0  # 0 = all; tests use a small cap


# ---------------------------------------------------------------- data

def random_corruption(fps: float, cfg: OfflineConfig, rng: np.random.Generator) -> Corruption:
    """One draw of jitter (and the paper's gaps) from the training mix, at a take rate ``fps``."""
    lo, hi = cfg.sigma_range
    sigma = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    noise = {"jitter_sigma": sigma}
    if rng.uniform() < cfg.heavy_tails:
        noise["tail_df"] = float(rng.uniform(3.0, 6.0))
    if rng.uniform() < cfg.spikes:
        noise |= {"spike_prob": float(rng.uniform(0.002, 0.03)), "spike_deg": float(rng.uniform(10, 40))}
    if rng.uniform() < cfg.wobble:
        noise["wobble_deg"] = float(rng.uniform(0.2, 2.0))
    if rng.uniform() < cfg.level_change:
        noise |= {"change_s": float(rng.uniform(1.0, 5.0)), "change_ratio": 3.0}
    scale = fps / PAPER_FPS
    u = rng.uniform()
    if u < cfg.paper_gaps:
        gaps = {"gap_start_prob": source_start_prob(0.10, fps), "gap_mean": 100.0 / 3.0 * scale,
                "gap_max": int(round(100 * scale))}
    elif u < cfg.paper_gaps + cfg.some_gaps:
        gap_max = int(round(rng.uniform(10, 100) * scale))
        gaps = {"gap_start_prob": source_start_prob(rng.uniform(0.01, 0.10), fps),
                "gap_mean": gap_max / 3.0, "gap_max": gap_max}
    else:
        gaps = {}
    return Corruption(**noise, **gaps)


def occlude(raw: np.ndarray, cfg: OfflineConfig, rng: np.random.Generator) -> np.ndarray:
    """The long outages of a camera on a 30-fps take: one arm missing all take, or one arm hidden
    for 0.5-3 s one to three times."""
    out = raw.copy()
    n = len(out)
    u = rng.uniform()
    if u < cfg.arm_missing:
        out[:, int(rng.integers(2))] = np.nan
    elif u < cfg.arm_missing + cfg.occlusion and n > 20:
        for _ in range(int(rng.integers(1, 4))):
            length = int(rng.integers(15, 91))
            start = int(rng.integers(0, max(1, n - length)))
            out[start:start + length, int(rng.integers(2))] = np.nan
    return out


@dataclass
class Example:
    """One corrupted take: input channels ``(CHANNELS, n)``, the interpolation and clean ``(n, 2)``."""

    x: np.ndarray
    base: np.ndarray
    clean: np.ndarray
    walking: bool


def _clean_source(take: Take, cfg: OfflineConfig) -> np.ndarray:
    if cfg.max_frames_per_take and len(take.elbows) > cfg.max_frames_per_take:
        return take.elbows[:cfg.max_frames_per_take]
    return take.elbows


def _speed(fps: float, cfg: OfflineConfig, rng: np.random.Generator) -> float:
    """The take's rate times a log-uniform motion-speed factor."""
    lo, hi = cfg.speed_range
    return fps * float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _reshaped(clean: np.ndarray, cfg: OfflineConfig, rng: np.random.Generator) -> np.ndarray:
    """``clean`` ``(n, 2)`` with its swing around each arm's mean scaled and each arm offset."""
    lo, hi = cfg.swing_range
    scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    mean = clean.mean(axis=0)
    out = mean + scale * (clean - mean) + rng.normal(0.0, cfg.offset_deg, 2)
    return np.clip(out, 0.0, 180.0)


def examples(takes: list[Take], cfg: OfflineConfig, fitted: Fitted, rng: np.random.Generator
             ) -> Iterator[Example]:
    """The corrupted training takes (each subject's share of ``cfg.draws`` per take, walks
    ``walk_weight`` times more), each at a random speed and swing size."""
    draws = draws_per_subject(takes, cfg.draws)
    for take in takes:
        count = int(round(draws[take.subject] * (cfg.walk_weight if take.walking else 1.0)))
        for _ in range(count):
            fps = _speed(take.fps, cfg, rng)
            clean = _reshaped(_clean_source(take, cfg), cfg, rng)
            c = corrupt(clean, fps, random_corruption(fps, cfg, rng), rng)
            raw = occlude(c.raw, cfg, rng)
            f = features(raw, fitted)
            if not (np.isfinite(f.x).all() and np.isfinite(f.base).all()):
                raise ValueError(f"non-finite input channels for a corruption of {take.name}")
            if f.usable and len(raw) >= 8:
                yield Example(f.x, f.base, c.clean, take.walking)


def _weighted(takes: list[Take], cfg: OfflineConfig) -> list[Take]:
    """``takes`` with each walk repeated ``walk_weight`` times (rounded)."""
    return [t for t in takes for _ in range(int(round(cfg.walk_weight)) if t.walking else 1)]


def fit_smoothers(takes: list[Take], cfg: OfflineConfig, rng: np.random.Generator,
                  penalty: float = 1e-4) -> np.ndarray:
    """The smoother bank of :class:`Fitted` ``(len(SMOOTHER_SIGMAS), 2 SMOOTHER_HALF + 1)``: for
    each level, the symmetric linear smoother with the least squared error on Gaussian jitter of
    that level (every take at its own speed, walks ``walk_weight`` times, both arms pooled; a
    small ridge penalty), constrained to sum to 1 (a constant stays a constant). Closed form. At
    random speeds instead, as the network trains, the filters came out weaker: 0.667 against
    0.639 deg RMSE at 1 deg of jitter on held-out walks (docs/offline_model.md)."""
    h = SMOOTHER_HALF
    filters = []
    for sigma in SMOOTHER_SIGMAS:
        xs, ys = [], []
        for take in _weighted(takes, cfg):
            c = corrupt(_clean_source(take, cfg), take.fps, Corruption(jitter_sigma=sigma), rng)
            for arm in (0, 1):
                x = c.raw[:, arm]
                win = np.lib.stride_tricks.sliding_window_view(
                    np.concatenate([np.full(h, x[0]), x, np.full(h, x[-1])]), 2 * h + 1)
                xs.append(np.delete(win - win[:, h:h + 1], h, axis=1))  # relative to the centre
                ys.append(c.clean[:, arm] - x)
        a, y = np.concatenate(xs), np.concatenate(ys)
        w = np.linalg.solve(a.T @ a + penalty * len(a) * np.eye(a.shape[1]), a.T @ y)
        filters.append(np.insert(w, h, 1.0 - w.sum()))
    return np.array(filters)


def fit_bridge(takes: list[Take], cfg: OfflineConfig, filters: np.ndarray, rng: np.random.Generator
               ) -> np.ndarray:
    """The curved bridges' damping per noise-level bin and gap-length bin (:class:`Fitted`):
    least squares of the clean curve's offset from the straight line on the curve's offset at
    damping 1, over the gaps of ``cfg.draws`` training corruptions of every take (smoothed by
    ``filters`` as the runtime does, binned by the arm's median noise level), both arms pooled;
    clipped to [0, 1]. Closed form."""
    shape = (len(BRIDGE_NOISE_BINS) + 1, len(BRIDGE_BINS) + 1)
    fitted = Fitted(SMOOTHER_SIGMAS, filters, np.zeros(shape))
    num, den = np.zeros(shape), np.zeros(shape)
    for take in takes:
        for _ in range(cfg.draws):
            fps = _speed(take.fps, cfg, rng)
            c = corrupt(_clean_source(take, cfg), fps, random_corruption(fps, cfg, rng), rng)
            raw = occlude(c.raw, cfg, rng)
            for arm in (0, 1):
                seen = np.isfinite(raw[:, arm])
                if seen.sum() < 2:
                    continue
                level = noise_level(raw[:, arm], seen)
                smooth = adaptive_smooth(interpolate(raw[:, arm], seen), seen, level, fitted)
                u, line, offset, bins = bridge_curve_terms(smooth, len(smooth) + 1)
                row = int(np.searchsorted(BRIDGE_NOISE_BINS, float(np.median(level))))
                np.add.at(num[row], bins, offset * (c.clean[u, arm] - line))
                np.add.at(den[row], bins, offset * offset)
    return np.round(np.clip(num / np.maximum(den, 1e-9), 0.0, 1.0), 3)


def fit_classical(takes: list[Take], cfg: OfflineConfig) -> Fitted:
    """The smoother bank and the bridges' damping, each from its own random stream."""
    filters = fit_smoothers(takes, cfg, np.random.default_rng([cfg.seed, 1]))
    return Fitted(SMOOTHER_SIGMAS, filters, fit_bridge(takes, cfg, filters,
                                                       np.random.default_rng([cfg.seed, 2])))


OPEN_ROWS = [ROW_OPEN, CHANNELS_PER_ARM + ROW_OPEN]  # where the correction applies, both arms
MIRROR = np.r_[np.arange(CHANNELS_PER_ARM, 2 * CHANNELS_PER_ARM), np.arange(CHANNELS_PER_ARM),
               2 * CHANNELS_PER_ARM:CHANNELS]  # the channel order of the left/right mirrored take


def _crop(ex: Example, length: int, rng: np.random.Generator, mirror: bool
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random crop of ``length`` frames (a shorter take zero-padded): input, target correction
    and the loss mask (the samples the network corrects)."""
    n = ex.x.shape[1]
    a = int(rng.integers(0, max(1, n - length + 1)))
    b = min(n, a + length)
    x = np.zeros((CHANNELS, length), np.float32)
    y = np.zeros((2, length), np.float32)
    m = np.zeros((2, length), np.float32)
    x[:, :b - a] = ex.x[:, a:b]
    y[:, :b - a] = ((ex.clean[a:b] - ex.base[a:b]) / DIFF_SCALE).T
    m[:, :b - a] = x[OPEN_ROWS, :b - a]  # the loss counts the samples the network corrects
    if mirror:
        x, y, m = x[MIRROR], y[::-1], m[::-1]
    return x, y, m


# ---------------------------------------------------------------- network

class OfflineNet(nn.Module):
    """Channels ``(B, CHANNELS, n)`` -> the correction ``(B, 2, n)`` of the base curve (deg).

    An input 1x1 convolution, residual blocks ``h + W1 relu(W3_d relu(h))`` with a kernel-3
    convolution dilated by d, and a 1x1 output (x DIFF_SCALE deg), applied only where a sample
    is missing and no candidate fill exists (ROW_OPEN): seen samples keep the noise-adaptive
    smooth, the long gaps of a periodic motion the average of the candidates. Measured on
    held-out walks, corrections there, and learned weights over the candidates, made the output
    worse (docs/offline_model.md). The output layer starts at zero (the base curve). Zero padding
    at the take's ends."""

    def __init__(self, hidden: int = 32, dilations: tuple[int, ...] = (1, 2, 4, 8)) -> None:
        super().__init__()
        self.dilations = tuple(dilations)
        self.inp = nn.Conv1d(CHANNELS, hidden, 1)
        self.wide = nn.ModuleList(nn.Conv1d(hidden, hidden, 3, dilation=d, padding=d)
                                  for d in self.dilations)
        self.mix = nn.ModuleList(nn.Conv1d(hidden, hidden, 1) for _ in self.dilations)
        self.out = nn.Conv1d(hidden, 2, 1)
        with torch.no_grad():
            self.out.weight.zero_()
            self.out.bias.zero_()

    @property
    def reach(self) -> int:
        """Frames each way that one output frame depends on."""
        return sum(self.dilations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for wide, mix in zip(self.wide, self.mix, strict=True):
            h = h + mix(torch.relu(wide(torch.relu(h))))
        return self.out(torch.relu(h)) * DIFF_SCALE * x[:, OPEN_ROWS]


# ---------------------------------------------------------------- training

def relative_loss(out: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean over crops and arms (those with a sample in ``mask``) of the squared error on the
    masked samples relative to the base curve's own there.

    Plain MSE on a mix of corruptions is the arm missing all take: it weighs a hundred times more
    than a short gap, and the network learns that alone. Relative to what the base leaves, every
    crop counts as much at every size of error."""
    n = mask.sum(-1)
    err = ((out - target) ** 2 * mask).sum(-1)
    ref = (target ** 2 * mask).sum(-1)
    ratio = torch.where(n > 0, err / (ref + 2.5e-5 * n + 1e-9), torch.zeros_like(err))
    return ratio.sum() / (n > 0).sum().clamp(min=1)


def train_offline(takes: list[Take], cfg: OfflineConfig, progress: bool = True
                  ) -> tuple[OfflineNet, Fitted, dict]:
    """Fit the classical parts and train the offline network on ``takes``; returns both and a log
    (losses, data sizes)."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    start = time.monotonic()
    fitted = fit_classical(takes, cfg)
    pool = list(examples(takes, cfg, fitted, rng))
    if not pool:
        raise ValueError("no training takes")
    frames = np.array([e.x.shape[1] for e in pool], dtype=np.float64)
    pick = frames / frames.sum()  # a crop's take: in proportion to its frames
    net = OfflineNet(cfg.hidden, cfg.dilations)
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps = cfg.epochs * cfg.steps_per_epoch
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, max(steps, 1))
    bar = Progress(cfg.epochs, "offline", enabled=progress)
    losses, relative = [], []
    for _ in range(cfg.epochs):
        total = count = rel = 0.0
        for _ in range(cfg.steps_per_epoch):
            chosen = rng.choice(len(pool), cfg.batch, p=pick)
            parts = [_crop(pool[i], cfg.crop, rng, bool(rng.integers(2))) for i in chosen]
            x, y, m = (torch.from_numpy(np.stack([p[j] for p in parts])) for j in range(3))
            optimiser.zero_grad()
            out = net(x) / DIFF_SCALE
            loss = relative_loss(out, y, m)
            loss.backward()
            optimiser.step()
            schedule.step()
            with torch.no_grad():
                total += float((((out - y) * m) ** 2).sum())
                count += float(m.sum())
                rel += loss.item() / cfg.steps_per_epoch
        losses.append(total / max(count, 1.0) * DIFF_SCALE ** 2)  # plain MSE of missing samples
        relative.append(rel)
        bar.step(f"relative {rel:.4f}, mse {losses[-1]:.2f}")
    bar.close()
    log = {"relative_loss": relative, "loss_deg2": losses, "examples": len(pool), "frames": int(frames.sum()),
           "seconds": time.monotonic() - start}
    return net, fitted, log


def config_dict(cfg: OfflineConfig) -> dict:
    return asdict(cfg)


# ---------------------------------------------------------------- export

def to_onnx(net: OfflineNet, fitted: Fitted, metadata: dict[str, str]) -> onnx.ModelProto:
    """The ONNX model of :class:`OfflineNet`, written node by node: input ``x`` ``(1, CHANNELS,
    n)``, output ``y`` ``(1, 2, n)`` (deg), float32 (onnxruntime's CPU Conv has no float64)."""
    nodes, inits = [], []

    def const(value: np.ndarray, name: str) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    def conv(x: str, layer: nn.Conv1d, name: str) -> str:
        w = const(layer.weight.detach().cpu().numpy(), f"{name}_w")
        b = const(layer.bias.detach().cpu().numpy(), f"{name}_b")
        d = int(layer.dilation[0])
        pad = int(layer.padding[0])
        nodes.append(helper.make_node("Conv", [x, w, b], [name], dilations=[d], pads=[pad, pad],
                                      kernel_shape=[int(layer.kernel_size[0])]))
        return name

    def relu(x: str, name: str) -> str:
        nodes.append(helper.make_node("Relu", [x], [name]))
        return name

    h = conv("x", net.inp, "inp")
    for i, (wide, mix) in enumerate(zip(net.wide, net.mix, strict=True)):
        y = conv(relu(conv(relu(h, f"a{i}"), wide, f"wide{i}"), f"b{i}"), mix, f"mix{i}")
        nodes.append(helper.make_node("Add", [h, y], [f"h{i}"]))
        h = f"h{i}"
    out = conv(relu(h, "a_out"), net.out, "out")
    inits.append(numpy_helper.from_array(np.array(OPEN_ROWS, dtype=np.int64), "open_index"))
    nodes += [helper.make_node("Gather", ["x", "open_index"], ["open"], axis=1),
              helper.make_node("Mul", [out, const(np.float32(DIFF_SCALE), "scale")], ["deg"]),
              helper.make_node("Mul", ["deg", "open"], ["y"])]
    graph = helper.make_graph(
        nodes, "OfflineNet",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, CHANNELS, "frames"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, "frames"])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mocapfilter")
    model.ir_version = 8
    helper.set_model_props(model, metadata | {"mocapfilter.reach": str(net.reach),
                                              "mocapfilter.fitted": fitted.to_json(),
                                              "mocapfilter.channels": str(CHANNELS),
                                              "mocapfilter.fps": f"{PIPELINE_FPS:g}"})
    onnx.checker.check_model(model)
    return model


def save_offline(net: OfflineNet, fitted: Fitted, folder: str | Path, name: str = "offline") -> Path:
    """Write ``offline.onnx`` (the network; the classical parts as metadata) into ``folder``."""
    path = Path(folder) / ONNX_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(to_onnx(net, fitted, {"mocapfilter.name": name, "mocapfilter.kind": "offline"}), path)
    return path


def train_and_save(takes: list[Take], folder: str | Path, cfg: OfflineConfig, command: str = "",
                   progress: bool = True) -> Path:
    """Train on ``takes`` and write ``offline.onnx`` and ``training.json`` into ``folder``."""
    folder = Path(folder)
    net, fitted, log = train_offline(takes, cfg, progress=progress)
    path = save_offline(net, fitted, folder)
    record = {
        "name": "offline",
        "config": config_dict(cfg),
        "subjects": sorted({t.subject for t in takes}),
        "takes": len(takes),
        "frames_30fps": int(sum(len(t.elbows) * PIPELINE_FPS / t.fps for t in takes)),
        "reach_frames": net.reach,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "log": log,
        "command": command,
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)",
        "environment": {"python": platform.python_version(), "torch": torch.__version__,
                        "onnx": onnx.__version__},
        "sha256": {ONNX_FILE: sha256(path)},
    }
    (folder / "training.json").write_text(json.dumps(record, indent=1) + "\n")
    return folder


QUICK = dict(hidden=8, dilations=(1, 2, 4, 8), draws=1, epochs=2, steps_per_epoch=10, crop=96,
             batch=4, max_frames_per_take=400)  # a tiny run: smoke tests


def write_card(folder: str | Path, accuracy_md: str = "", speed_md: str = "") -> Path:
    """Write ``MODEL_CARD.md`` from ``training.json`` (and measured tables, when given)."""
    folder = Path(folder)
    record = json.loads((folder / "training.json").read_text())
    cfg, log = record["config"], record["log"]
    fitted = load_fitted(folder / ONNX_FILE)
    lines = [
        "# Model card: `offline`",
        "",
        "The whole-take model for recorded files (`mocapfilter clean`): it sees a take in both "
        "directions, so every gap is filled from both of its ends, with seconds of context, the "
        "same phase of the neighbouring cycles of a periodic motion and the other arm. Runtime: "
        "`mocapfilter.models.offline` (numpy + onnxruntime); design and measurements: "
        "docs/offline_model.md.",
        "",
        "## What it computes",
        "",
        "1. Per arm, a robust local noise level (the median of the seen samples' residuals from the "
        "cubic through their neighbours, over about 3 s); a seen sample more than 6 noise levels "
        "and 5 deg off the median of its 7-frame neighbourhood, and off both seen neighbours on "
        "one side by more than half that, is an outlier and counts as missing (spikes, the far "
        "tail of heavy-tailed jitter; fast real motion passes through its neighbours).",
        "2. A noise-adaptive smooth of the seen samples: a bank of least-squares symmetric linear "
        f"smoothers (33 taps), one per jitter level {', '.join(f'{s:g}' for s in fitted.sigmas)} "
        "deg, fitted on the training takes at their own speed and blended by log level.",
        "3. Across every gap between seen samples, the live cleaner's curved bridge (a cubic through "
        "the gap's ends with the motion's end slopes, damped toward the straight line), here with "
        "the whole take as lookahead and the damping fitted per noise level and gap length.",
        "4. In each gap of 6 frames or more of a periodic motion (periodicity >= 0.4: the "
        "autocorrelation's rise after its dip, within cycles of 0.67-2 s), candidate fills: the "
        "best-matching stretch of the same arm one cycle away and of the other arm at any lag "
        "within 2 s, each fitted to the 12 seen samples each side of the gap by an offset and a "
        "slope and soft-weighted over lags, and the other arm half a cycle away (walking swings "
        "the arms in antiphase); the base curve there is the average of the bridge and the "
        "candidates. An arm never seen starts from the other arm half a cycle away (or its mean, "
        "as an input only).",
        f"5. A non-causal dilated convolutional network (`{ONNX_FILE}`) over {CHANNELS} input rows "
        "(per arm: the base curve, missing mask, distance to the nearest seen sample, log noise "
        "level, the raw residual in noise levels, the candidates and their fits, where it "
        "applies; a row of ones) corrects the base where a sample is missing and no candidate "
        f"exists; {len(cfg['dilations'])} residual blocks of {cfg['hidden']} channels, dilations "
        f"{', '.join(map(str, cfg['dilations']))}: {record['reach_frames']} frames "
        f"({record['reach_frames'] / PIPELINE_FPS:.1f} s) of context each way, "
        f"{record['parameters']} parameters. Corrections of seen samples and learned weights over "
        "the candidates were tried and made held-out walks worse (docs/offline_model.md).",
        STEP_SIX,
        STEP_SEVEN,
        "",
        "Inputs and outputs are degrees (0 = straight arm) at 30 fps, NaN = missing; the output is "
        "clipped to 0-180 deg and is NaN where nothing can be estimated: neither arm seen all "
        "take, an arm never seen beside one whose motion does not repeat, more than 1 s before "
        "an arm's first (after its last) seen sample with no template there. What the whole take "
        "decides (outliers, noise levels, each arm's cycle) is measured once; then the features "
        f"and the network run on chunks of {CHUNK:,} frames, each from the frames it depends on "
        "(the network's reach, half a cycle, every gap it cuts, whole): the output does not "
        "depend on the chunking (bit for bit, tested), and memory stays flat in the take's "
        "length (docs/benchmarks.md).",
        "",
        "## Files",
        "",
        "| file | sha256 |",
        "|---|---|",
        f"| `{ONNX_FILE}` | `{sha256(folder / ONNX_FILE)}` |",
        "",
        "ONNX metadata: `mocapfilter.reach` (frames), `mocapfilter.channels`, `mocapfilter.fitted` "
        "(JSON: the smoother bank and the bridges' damping table).",
        "",
        "## Training",
        "",
        f"- Data: CMU Graphics Lab Motion Capture Database, subjects {', '.join(record['subjects'])} "
        f"({record['takes']} takes, {record['frames_30fps']} frames at 30 fps): walking, running, "
        "balancing, everyday actions.",
        "- Corruptions (each draw): jitter 0.2-6 deg log-uniform, Student-t tails (3-6 degrees of "
        "freedom) in 35 %, spikes in 30 %, a slow wobble in 25 %, a level changing within the "
        "take in 30 %; the paper's gaps at full strength in 30 %, a lighter mix in 30 %; one arm "
        "hidden 0.5-3 s (1-3 times) in 35 %, an arm missing all take in 12 %; motion speed "
        "0.6-1.8x, swing size 0.6-2x, a random offset per arm; walks weighted "
        f"{cfg['walk_weight']:g}x; left/right mirrored crops.",
        f"- Seed: {cfg['seed']}; configuration: `{json.dumps(cfg, sort_keys=True)}`",
        f"- {log['examples']} corrupted takes ({log['frames']} frames); Adam, cosine schedule, "
        f"{cfg['epochs']} x {cfg['steps_per_epoch']} steps of {cfg['batch']} crops of "
        f"{cfg['crop']} frames; loss: the squared error on the samples it corrects relative to the "
        f"base curve's, per crop and arm; final {log['relative_loss'][-1]:.4f} (first epoch "
        f"{log['relative_loss'][0]:.4f}).",
        f"- Bridge damping (rows: median noise up to {', '.join(f'{b:g}' for b in BRIDGE_NOISE_BINS)}"
        f", above deg; columns: gaps of 1-6, 7-15, 16-25, over 25 frames): "
        f"`{json.dumps(fitted.bridge.tolist())}`",
        f"- Reproduce: `{record['command']}` ({log['seconds']:.0f} s on {record['machine']}).",
        f"- Environment: {json.dumps(record['environment'])}",
        "",
        "## Held-out accuracy",
        "",
        accuracy_md or "See docs/offline_model.md.",
        "",
        *(["## Speed", "", speed_md, ""] if speed_md else []),
        "The data used to train this model was obtained from mocap.cs.cmu.edu. The database was "
        "created with funding from NSF EIA-0196217.",
        "",
    ]
    path = folder / "MODEL_CARD.md"
    path.write_text("\n".join(lines))
    return path


def load_fitted(path: Path) -> Fitted:
    """The classical parts stored in an exported model's metadata."""
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    return Fitted.from_json(meta["mocapfilter.fitted"])

