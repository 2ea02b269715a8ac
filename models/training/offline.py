"""Training of the whole-take offline model (torch): data, network, training, ONNX export.

The data: every CMU take, corrupted many times with a spread of real-sensor noise (jitter of
0.2-6 deg log-uniform, Student-t tails, outlier spikes, a slow wobble, a level changing within the
take), the paper's gaps, one-arm occlusions of 0.5-3 s and an arm missing all take, each at a
random motion speed; the input channels are :func:`mocapfilter.models.offline.features` of the
corrupted take, the target the clean curve. Left/right mirrored copies (the channels of the two
arms swapped) teach it to treat both arms alike.

The network: a non-causal stack of dilated 1-D convolutions (residual blocks, ReLU) whose output is
a correction (deg) of the interpolated curve; its receptive field (``reach`` frames each way) is
several seconds. Trained with Adam on random crops, MSE (the benchmark's RMSE), seeded.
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
    CANDIDATES,
    CHANNELS,
    CHANNELS_PER_ARM,
    DIFF_SCALE,
    ONNX_FILE,
    ROW_LEVEL,
    ROW_MISSING,
    SMOOTHER_HALF,
    SMOOTHER_SIGMAS,
    Smoothers,
    features,
)
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.package import sha256
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.train import draws_per_subject
from mocapfilter.skeleton.resample import PIPELINE_FPS

OPSET = 17


@dataclass(frozen=True)
class OfflineConfig:
    """Every knob of an offline training run; saved in training.json and the model card."""

    seed: int = 0
    hidden: int = 32  # channels of the convolution stack
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 1, 2, 4)  # one residual block each
    draws: int = 6  # corruptions of the largest subject's takes (smaller subjects get more)
    epochs: int = 30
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


def examples(takes: list[Take], cfg: OfflineConfig, bank: Smoothers, rng: np.random.Generator
             ) -> Iterator[Example]:
    """The corrupted training takes (each subject's share of ``cfg.draws`` per take)."""
    draws = draws_per_subject(takes, cfg.draws)
    for take in takes:
        for _ in range(draws[take.subject]):
            fps = _speed(take.fps, cfg, rng)
            c = corrupt(_clean_source(take, cfg), fps, random_corruption(fps, cfg, rng), rng)
            raw = occlude(c.raw, cfg, rng)
            f = features(raw, bank)
            if not (np.isfinite(f.x).all() and np.isfinite(f.base).all()):
                raise ValueError(f"non-finite input channels for a corruption of {take.name}")
            if f.usable and len(raw) >= 8:
                yield Example(f.x, f.base, c.clean, take.walking)


def fit_smoothers(takes: list[Take], cfg: OfflineConfig, rng: np.random.Generator,
                  penalty: float = 1e-4) -> Smoothers:
    """The bank of :class:`Smoothers`: for each level of SMOOTHER_SIGMAS, the symmetric linear
    smoother of 2 SMOOTHER_HALF + 1 taps with the least squared error on Gaussian jitter of that
    level (every take, at a random speed, both arms pooled; a small ridge penalty), constrained
    to sum to 1 (a constant stays a constant). Closed form."""
    h = SMOOTHER_HALF
    filters = []
    for sigma in SMOOTHER_SIGMAS:
        xs, ys = [], []
        for take in takes:
            fps = _speed(take.fps, cfg, rng)
            c = corrupt(_clean_source(take, cfg), fps, Corruption(jitter_sigma=sigma), rng)
            for arm in (0, 1):
                x = c.raw[:, arm]
                win = np.lib.stride_tricks.sliding_window_view(
                    np.concatenate([np.full(h, x[0]), x, np.full(h, x[-1])]), 2 * h + 1)
                xs.append(np.delete(win - win[:, h:h + 1], h, axis=1))  # relative to the centre
                ys.append(c.clean[:, arm] - x)
        a, y = np.concatenate(xs), np.concatenate(ys)
        w = np.linalg.solve(a.T @ a + penalty * len(a) * np.eye(a.shape[1]), a.T @ y)
        filters.append(np.insert(w, h, 1.0 - w.sum()))
    return Smoothers(SMOOTHER_SIGMAS, np.array(filters))


MIRROR = np.r_[np.arange(CHANNELS_PER_ARM, 2 * CHANNELS_PER_ARM), np.arange(CHANNELS_PER_ARM),
               2 * CHANNELS_PER_ARM:CHANNELS]  # the channel order of the left/right mirrored take


def _crop(ex: Example, length: int, rng: np.random.Generator, mirror: bool
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random crop of ``length`` frames (a shorter take zero-padded): input, target correction
    and the loss mask."""
    n = ex.x.shape[1]
    a = int(rng.integers(0, max(1, n - length + 1)))
    b = min(n, a + length)
    x = np.zeros((CHANNELS, length), np.float32)
    y = np.zeros((2, length), np.float32)
    m = np.zeros((2, length), np.float32)
    x[:, :b - a] = ex.x[:, a:b]
    y[:, :b - a] = ((ex.clean[a:b] - ex.base[a:b]) / DIFF_SCALE).T
    m[:, :b - a] = 1.0
    seen = x[[1, CHANNELS_PER_ARM + 1], :] == 0
    m = np.where(seen, m, -m)  # the mask carries which samples were seen: +1 seen, -1 missing
    if mirror:
        x, y, m = x[MIRROR], y[::-1], m[::-1]
    return x, y, m


# ---------------------------------------------------------------- network

def _arm_rows(*rows: int) -> list[int]:
    """Input rows of both arms: the given rows of the left arm, then the same of the right."""
    return [r + arm * CHANNELS_PER_ARM for arm in (0, 1) for r in rows]


MISSING_ROWS = _arm_rows(ROW_MISSING)
LEVEL_ROWS = _arm_rows(ROW_LEVEL)
FILL_ROWS = _arm_rows(*(d for d, _ in CANDIDATES))  # candidate fills: differences from the base
EXISTS_ROWS = _arm_rows(*(e for _, e in CANDIDATES))  # ... > 0 where a candidate exists
K = len(CANDIDATES)
LOGIT_LIMIT = 30.0  # candidate logits are clipped to +-this (exp stays finite in float32)
OUTPUTS = 2 * (1 + K) + 2 + 2  # per arm: logits (the base, each candidate), a free fill, seen


class OfflineNet(nn.Module):
    """Channels ``(B, CHANNELS, n)`` -> the correction ``(B, 2, n)`` of the base curve (deg).

    An input 1x1 convolution, residual blocks ``h + W1 relu(W3_d relu(h))`` with a kernel-3
    convolution dilated by d, and a 1x1 output layer whose rows are read per arm as:

    - where the sample is missing, weights over the candidate fills (the base itself, the
      same-arm and other-arm templates, the other arm half a cycle away; a softmax over those that
      exist there), plus a free correction (x DIFF_SCALE deg): a learned choice among classical
      fills generalises from little walking data where a free-form fill does not (measured);
    - where it is seen, a correction in units of its local noise level, so that at 0.2 deg and at
      6 deg of jitter the network works at the same scale.

    The output layer starts at zero: equal weights over the candidates, seen samples on the base.
    Zero padding at the take's ends."""

    def __init__(self, hidden: int = 32, dilations: tuple[int, ...] = (1, 2, 4, 8)) -> None:
        super().__init__()
        self.dilations = tuple(dilations)
        self.inp = nn.Conv1d(CHANNELS, hidden, 1)
        self.wide = nn.ModuleList(nn.Conv1d(hidden, hidden, 3, dilation=d, padding=d)
                                  for d in self.dilations)
        self.mix = nn.ModuleList(nn.Conv1d(hidden, hidden, 1) for _ in self.dilations)
        self.out = nn.Conv1d(hidden, OUTPUTS, 1)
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
        out = self.out(torch.relu(h))
        b, n = x.shape[0], x.shape[2]
        weight = torch.exp(out[:, :2 * (1 + K)].clamp(-LOGIT_LIMIT, LOGIT_LIMIT)).reshape(b, 2, 1 + K, n)
        exists = (x[:, EXISTS_ROWS] > 0).to(x.dtype).reshape(b, 2, K, n)
        fills = x[:, FILL_ROWS].reshape(b, 2, K, n)
        chosen = weight[:, :, 1:] * exists
        fill = (chosen * fills).sum(2) / (weight[:, :, 0] + chosen.sum(2))
        gap = (fill + out[:, 2 * (1 + K):2 * (1 + K) + 2]) * DIFF_SCALE
        seen = torch.exp(x[:, LEVEL_ROWS]) * out[:, 2 * (1 + K) + 2:]
        missing = x[:, MISSING_ROWS]
        return missing * gap + (1.0 - missing) * seen


# ---------------------------------------------------------------- training

def relative_loss(out: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean over crops and arms of the squared error relative to the interpolation's own
    (zero correction), on the seen samples and on the missing ones separately, the two added.

    Plain MSE on a mix of corruptions is all gaps: an arm missing all take weighs a thousand times
    more than the jitter of a seen arm at 0.5 deg, and the network learns to fill and not to
    smooth. Relative to what the interpolation leaves, every crop counts as much at every level."""
    terms = []
    for part in (mask > 0, mask < 0):
        w = part.to(out.dtype)
        n = w.sum(-1)
        err = ((out - target) ** 2 * w).sum(-1)
        ref = (target ** 2 * w).sum(-1)
        has = n > 0
        terms.append(torch.where(has, err / (ref + 2.5e-5 * n + 1e-9), torch.zeros_like(err)))
    return (terms[0] + terms[1]).mean()


def train_offline(takes: list[Take], cfg: OfflineConfig, progress: bool = True
                  ) -> tuple[OfflineNet, Smoothers, dict]:
    """Fit the smoother bank and train the offline network on ``takes``; returns both and a log
    (losses, data sizes)."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    start = time.monotonic()
    bank = fit_smoothers(takes, cfg, np.random.default_rng([cfg.seed, 1]))
    pool = list(examples(takes, cfg, bank, rng))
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
                count += float(m.abs().sum())
                rel += loss.item() / cfg.steps_per_epoch
        losses.append(total / max(count, 1.0) * DIFF_SCALE ** 2)  # plain MSE, deg^2
        relative.append(rel)
        bar.step(f"relative {rel:.4f}, mse {losses[-1]:.2f}")
    bar.close()
    log = {"relative_loss": relative, "loss_deg2": losses, "examples": len(pool), "frames": int(frames.sum()),
           "seconds": time.monotonic() - start}
    return net, bank, log


def config_dict(cfg: OfflineConfig) -> dict:
    return asdict(cfg)


# ---------------------------------------------------------------- export

def to_onnx(net: OfflineNet, bank: Smoothers, metadata: dict[str, str]) -> onnx.ModelProto:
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

    def op(kind: str, inputs: list[str], name: str, **attrs) -> str:
        nodes.append(helper.make_node(kind, inputs, [name], **attrs))
        return name

    def rows(x: str, index: list[int], name: str) -> str:
        inits.append(numpy_helper.from_array(np.array(index, dtype=np.int64), f"{name}_index"))
        return op("Gather", [x, f"{name}_index"], name, axis=1)

    def shaped(x: str, groups: int, name: str) -> str:  # (1, 2 groups, n) -> (1, 2, groups, n)
        inits.append(numpy_helper.from_array(np.array([1, 2, groups, -1], dtype=np.int64), f"{name}_shape"))
        return op("Reshape", [x, f"{name}_shape"], name)

    logits = rows(out, list(range(2 * (1 + K))), "logits")
    limit = (const(np.float32(-LOGIT_LIMIT), "lo"), const(np.float32(LOGIT_LIMIT), "hi"))
    weight = shaped(op("Exp", [op("Clip", [logits, *limit], "clipped")], "weight_flat"), 1 + K, "weight")
    inits.append(numpy_helper.from_array(np.array([0], dtype=np.int64), "base_index"))
    inits.append(numpy_helper.from_array(np.arange(1, 1 + K, dtype=np.int64), "cand_index"))
    base_w = op("Gather", [weight, "base_index"], "base_w", axis=2)  # (1, 2, 1, n)
    cand_w = op("Gather", [weight, "cand_index"], "cand_w", axis=2)  # (1, 2, K, n)
    exists = shaped(op("Cast", [op("Greater", [rows("x", EXISTS_ROWS, "exists_rows"),
                                              const(np.float32(0.0), "zero")], "exists_bool")],
                       "exists_flat", to=TensorProto.FLOAT), K, "exists")
    fills = shaped(rows("x", FILL_ROWS, "fill_rows"), K, "fills")
    chosen = op("Mul", [cand_w, exists], "chosen")
    inits.append(numpy_helper.from_array(np.array([2], dtype=np.int64), "axis2"))
    num = op("ReduceSum", [op("Mul", [chosen, fills], "weighted"), "axis2"], "num", keepdims=0)
    den = op("Add", [op("ReduceSum", [base_w, "axis2"], "base_sum", keepdims=0),
                     op("ReduceSum", [chosen, "axis2"], "cand_sum", keepdims=0)], "den")
    free = rows(out, [2 * (1 + K), 2 * (1 + K) + 1], "free")
    gap = op("Mul", [op("Add", [op("Div", [num, den], "fill"), free], "gap_sum"),
                     const(np.float32(DIFF_SCALE), "scale")], "gap")
    seen_out = rows(out, [2 * (1 + K) + 2, 2 * (1 + K) + 3], "seen_out")
    seen = op("Mul", [op("Exp", [rows("x", LEVEL_ROWS, "log_level")], "level"), seen_out], "seen_deg")
    missing = rows("x", MISSING_ROWS, "missing")
    op("Add", [op("Mul", [missing, gap], "gap_part"),
               op("Mul", [op("Sub", [const(np.float32(1.0), "one"), missing], "seen_mask"), seen],
                  "seen_part")], "y")
    graph = helper.make_graph(
        nodes, "OfflineNet",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, CHANNELS, "frames"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, "frames"])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mocapfilter")
    model.ir_version = 8
    helper.set_model_props(model, metadata | {"mocapfilter.reach": str(net.reach),
                                              "mocapfilter.smoothers": bank.to_json(),
                                              "mocapfilter.channels": str(CHANNELS),
                                              "mocapfilter.fps": f"{PIPELINE_FPS:g}"})
    onnx.checker.check_model(model)
    return model


def save_offline(net: OfflineNet, bank: Smoothers, folder: str | Path, name: str = "offline") -> Path:
    """Write ``offline.onnx`` (the network, the smoother bank as metadata) into ``folder``."""
    path = Path(folder) / ONNX_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(to_onnx(net, bank, {"mocapfilter.name": name, "mocapfilter.kind": "offline"}), path)
    return path


def train_and_save(takes: list[Take], folder: str | Path, cfg: OfflineConfig, command: str = "",
                   progress: bool = True) -> Path:
    """Train on ``takes`` and write ``offline.onnx`` and ``training.json`` into ``folder``."""
    folder = Path(folder)
    net, bank, log = train_offline(takes, cfg, progress=progress)
    path = save_offline(net, bank, folder)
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
