"""Training of the two cleaning models (torch), reproducible from a seed.

``paper``: the source paper's protocol: walking takes only, the 18 augmentations per take, gap network
on linearly interpolated input against jitter-only targets with Rprop for 250 epochs, noise network on
9 adjacent gap outputs against clean targets with scaled conjugate gradient. Left elbow as target; the
right elbow is cleaned with mirrored inputs.

``default``: every motion in the training data, a broad mix of corruptions (the paper's jitter and
gaps, long one-arm occlusions, a whole arm missing), the raw stream with its missing-sample mask as
input, both elbows at once, left/right mirrored copies; Adam on minibatches. Before that, two
classical estimates the gap stage uses in place of the network are fitted in closed form (ridge
regression): a fixed-lag smoother for fully seen windows and, from the walks, a regression of an
out-of-view arm on the other arm.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from mocapfilter.models.corruption import (
    DEFAULT_JITTER_SIGMA,
    PAPER_FPS,
    Corruption,
    CorruptTake,
    corrupt,
    paper_augmentations,
    source_start_prob,
)
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.nets import MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.scg import scg
from mocapfilter.models.windows import (
    BRIDGE_BINS,
    GAP_LOOKAHEAD,
    LATENCY,
    NOISE_HALF,
    PAPER_STRIDE,
    PAPER_TAPS,
    bridge_curve_terms,
    masked_windows,
    noise_windows,
)


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run; saved in the model card."""

    seed: int = 0
    paper_gap_epochs: int = 250  # Rprop, full batch (the paper)
    paper_noise_iterations: int = 300  # scaled conjugate gradient steps
    default_epochs: int = 12
    default_draws: int = 6  # random corruptions of each take
    default_past: int = 32  # frames of history the default gap stage sees
    default_hidden: int = 64
    default_noise_epochs: int = 4
    default_layers: int = 2  # hidden layers of the default gap stage
    default_relative: bool = True  # window values relative to the centre value (both stages)
    default_level: bool = True  # the centre values themselves as two more gap-stage inputs
    default_level_gate: bool = True  # ... but only where a centre sample is missing
    default_noise_hidden: int = 16
    default_arm_missing: float = 0.12  # share of training draws with one arm missing all take
    default_occlusion: float = 0.33  # share with one arm hidden for 0.3-2.5 s
    default_walk_weight: float = 1.0  # extra factor on the draws of walking takes
    default_speed_min: float = 0.6  # each draw replays its take at a log-uniform speed factor
    default_speed_max: float = 1.8  # in [min, max] (motion-speed augmentation)
    default_seen_bound: float = 2.0  # deg: largest gap-stage correction of a seen sample (0 = any)
    default_smoother: bool = True  # an arm seen all window: a fitted fixed-lag linear smoother
    default_regression: bool = True  # an arm out of view: a fitted regression on the other arm
    default_regression_walking: bool = True  # ... fitted on the walking takes only (Fig. 7's case)
    default_linear_bridges: bool = True  # a gap whose end is in the window stays interpolated
    default_bridge: int = 20  # frames: a gap ending within this many is output interpolated (<= 20)
    default_bridge_curve: bool = True  # ... on a fitted curve through the gap's end slopes, not a line
    default_bridge_prior: int = 50  # gaps: a curve bin fitted on this many keeps half its fitted bend
    batch: int = 1024
    lr: float = 2e-3
    max_frames_per_take: int = 0  # 0 = all; tests use a small cap


Report = Callable[[str], None]


def _seeded(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def _capped(take: Take, cfg: TrainConfig) -> np.ndarray:
    if cfg.max_frames_per_take and len(take.elbows) > cfg.max_frames_per_take:
        return take.elbows[: cfg.max_frames_per_take]
    return take.elbows


# ---------------------------------------------------------------- paper model

def _strided_left(x: np.ndarray) -> np.ndarray:
    """Paper gap-network inputs (left elbow as target) on interior frames of an interpolated take."""
    half = PAPER_STRIDE * (PAPER_TAPS // 2)
    offsets = (np.arange(PAPER_TAPS) - PAPER_TAPS // 2) * PAPER_STRIDE
    t = np.arange(half, len(x) - half)[:, None] + offsets
    return np.concatenate([x[t, 0], x[t, 1]], axis=1).astype(np.float32)


def paper_training_takes(takes: list[Take], cfg: TrainConfig) -> list[CorruptTake]:
    """The 18 augmentations of every walking take, at 30 fps."""
    rng = _seeded(cfg.seed)
    out = []
    for take in takes:
        if not take.walking:
            continue
        for corruption in paper_augmentations(DEFAULT_JITTER_SIGMA, take.fps):
            out.append(corrupt(_capped(take, cfg), take.fps, corruption, rng))
    return out


def train_paper(takes: list[Take], cfg: TrainConfig, progress: bool = True
                ) -> tuple[PaperGapNet, PaperNoiseNet, dict]:
    """Train the paper's two networks; returns them and a log of the losses."""
    corrupted = paper_training_takes(takes, cfg)
    if not corrupted:
        raise ValueError("the paper model trains on walking takes, and there are none")
    half = PAPER_STRIDE * (PAPER_TAPS // 2)
    x = np.concatenate([_strided_left(c.interpolated) for c in corrupted])
    y = np.concatenate([c.jittered[half:len(c.jittered) - half, :1] for c in corrupted])
    gap = PaperGapNet()
    xt, yt = torch.from_numpy(x), torch.from_numpy(y.astype(np.float32))
    optimiser = torch.optim.Rprop(gap.parameters())
    bar = Progress(cfg.paper_gap_epochs, "paper gap", enabled=progress)
    gap_losses = []
    for _ in range(cfg.paper_gap_epochs):
        optimiser.zero_grad()
        loss = nn.functional.mse_loss(gap(xt), yt)
        loss.backward()
        optimiser.step()
        gap_losses.append(loss.item())
        bar.step(f"mse {loss.item():.3f}")
    bar.close()
    noise, noise_losses = _train_paper_noise(gap, corrupted, cfg, progress)
    log = {"gap_loss": gap_losses, "noise_loss": noise_losses, "windows": int(len(x))}
    return gap, noise, log


def _train_paper_noise(gap: PaperGapNet, corrupted: list[CorruptTake], cfg: TrainConfig,
                       progress: bool) -> tuple[PaperNoiseNet, list[float]]:
    half = PAPER_STRIDE * (PAPER_TAPS // 2)
    xs, ys = [], []
    with torch.no_grad():
        for c in corrupted:
            inputs = _strided_left(c.interpolated)
            if len(inputs) <= 2 * NOISE_HALF:
                continue
            g = gap(torch.from_numpy(inputs)).numpy()  # frames half .. n-half
            windows = noise_windows(g)[NOISE_HALF:len(g) - NOISE_HALF, :, 0]  # frames 20 .. n-20
            xs.append(windows)
            ys.append(c.clean[half + NOISE_HALF:len(c.clean) - half - NOISE_HALF, :1])
    x = torch.from_numpy(np.concatenate(xs)).double()
    y = torch.from_numpy(np.concatenate(ys)).double()
    noise = PaperNoiseNet().double()
    params = list(noise.parameters())
    shapes = [p.shape for p in params]

    def closure(w: torch.Tensor) -> tuple[float, torch.Tensor]:
        _assign(params, shapes, w)
        for p in params:
            p.grad = None
        loss = nn.functional.mse_loss(noise(x), y)
        loss.backward()
        return loss.item(), torch.cat([p.grad.flatten() for p in params])

    bar = Progress(cfg.paper_noise_iterations, "paper noise", enabled=progress)
    w0 = torch.cat([p.detach().flatten() for p in params])
    w, history = scg(closure, w0, cfg.paper_noise_iterations)
    _assign(params, shapes, w)
    bar.step(f"mse {history[-1]:.3f}", cfg.paper_noise_iterations)
    bar.close()
    return noise.float(), history


def _assign(params: list[torch.Tensor], shapes: list[torch.Size], w: torch.Tensor) -> None:
    offset = 0
    with torch.no_grad():
        for p, shape in zip(params, shapes, strict=True):
            size = int(np.prod(shape))
            p.copy_(w[offset:offset + size].view(shape))
            offset += size


# ---------------------------------------------------------------- default model

JITTER_RANGE = (0.5, 2.0)  # training jitter: DEFAULT_JITTER_SIGMA times a uniform draw from this


def random_corruption(take_fps: float, rng: np.random.Generator) -> Corruption:
    """One draw from the default model's training mix of jitter and the paper's gaps."""
    scale = take_fps / PAPER_FPS
    gap_max = int(round(rng.uniform(0, 100) * scale))
    placement = rng.choice(np.array([None, "top", "middle", "bottom"], dtype=object))
    return Corruption(jitter_sigma=DEFAULT_JITTER_SIGMA * rng.uniform(*JITTER_RANGE),
                      gap_start_prob=source_start_prob(rng.uniform(0.0, 0.10), take_fps),
                      gap_mean=gap_max / 3.0, gap_max=gap_max, placement=placement)


def occlude(raw: np.ndarray, rng: np.random.Generator, arm_missing: float = 0.12,
            occlusion: float = 0.33) -> np.ndarray:
    """Add the long outages a camera really has: with some chance one arm hidden for 0.3-2.5 s,
    and with a smaller chance one arm missing for the whole take."""
    out = raw.copy()
    n = len(out)
    u = rng.uniform()
    arm = int(rng.integers(2))
    if u < arm_missing:
        out[:, arm] = np.nan
    elif u < arm_missing + occlusion and n > 10:
        length = int(rng.integers(9, 76))
        start = int(rng.integers(0, max(1, n - length)))
        out[start:start + length, arm] = np.nan
    return out


def draws_per_subject(takes: list[Take], base: int) -> dict[str, int]:
    """Corruption draws per take, so small subjects are not drowned by large ones.

    The largest subject gets ``base`` draws; a subject with k times fewer frames gets about
    ``base * sqrt(k)`` (at most 8x): walking (two subjects, ~1,300 frames at 30 fps) must still count
    next to 41,000 frames of everyday actions, without repeating it so often that it is memorised.
    """
    frames: dict[str, float] = {}
    for take in takes:
        frames[take.subject] = frames.get(take.subject, 0.0) + len(take.elbows) * 30.0 / take.fps
    largest = max(frames.values(), default=1.0)
    return {s: int(min(8 * base, round(base * (largest / max(f, 1.0)) ** 0.5)))
            for s, f in frames.items()}


def _speed(fps: float, cfg: TrainConfig, rng: np.random.Generator) -> float:
    """The take's rate times a log-uniform speed factor (motion-speed augmentation)."""
    if cfg.default_speed_max > cfg.default_speed_min:
        fps *= float(np.exp(rng.uniform(np.log(cfg.default_speed_min), np.log(cfg.default_speed_max))))
    return fps


def default_training_set(takes: list[Take], cfg: TrainConfig
                         ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Windows ``(N, past+1+16, 4)`` of corrupted input, clean targets ``(N, 2)``, and the
    [start, end) row range of every corrupted take (the noise stage needs whole takes)."""
    xs, ys, spans = [], [], []
    row = 0
    for raw, clean in _training_draws(takes, cfg, cfg.default_draws, _seeded(cfg.seed)):
        for flip in (False, True):  # left/right mirror: the model must treat both alike
            r, y = (raw[:, ::-1], clean[:, ::-1]) if flip else (raw, clean)
            xs.append(masked_windows(r, cfg.default_past).astype(np.float32))
            ys.append(y.astype(np.float32))
            spans.append((row, row + len(y)))
            row += len(y)
    return np.concatenate(xs), np.concatenate(ys), spans


def _training_draws(takes: list[Take], cfg: TrainConfig, base_draws: int, rng: np.random.Generator
                    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The default model's training corruptions, ``(raw, clean)`` at the draw's rate: per take
    its subject's share of ``base_draws`` (walks times ``default_walk_weight``), each at a random
    speed with a random mix of jitter and gaps, then the occlusions."""
    draws = draws_per_subject(takes, base_draws)
    for take in takes:
        clean_src = _capped(take, cfg)
        n_draws = draws[take.subject]
        if take.walking:
            n_draws = int(round(n_draws * cfg.default_walk_weight))
        for _ in range(n_draws):
            fps = _speed(take.fps, cfg, rng)
            c = corrupt(clean_src, fps, random_corruption(fps, rng), rng)
            yield occlude(c.raw, rng, cfg.default_arm_missing, cfg.default_occlusion), c.clean


def _minibatch_train(net: nn.Module, x: np.ndarray, y: np.ndarray, epochs: int, cfg: TrainConfig,
                     label: str, progress: bool) -> list[float]:
    """Adam with a cosine learning-rate decay; returns the mean loss of every epoch."""
    generator = torch.Generator().manual_seed(cfg.seed)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps = epochs * ((len(x) + cfg.batch - 1) // cfg.batch)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, max(steps, 1))
    bar = Progress(epochs, label, enabled=progress)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        for start in range(0, len(x), cfg.batch):
            index = order[start:start + cfg.batch]
            optimiser.zero_grad()
            loss = nn.functional.smooth_l1_loss(net(xt[index]), yt[index], beta=1.0)
            loss.backward()
            optimiser.step()
            schedule.step()
            total += loss.item() * len(index)
        losses.append(total / len(x))
        bar.step(f"mse {losses[-1]:.3f}")
    bar.close()
    return losses


def train_default(takes: list[Take], cfg: TrainConfig, progress: bool = True
                  ) -> tuple[MaskedGapNet, ResidualNoiseNet, dict]:
    """Train the default model's gap stage, then its noise stage on the gap stage's outputs."""
    x, y, spans = default_training_set(takes, cfg)
    taps = cfg.default_past + 1 + GAP_LOOKAHEAD
    gap = MaskedGapNet(taps, cfg.default_past, cfg.default_hidden, cfg.default_layers,
                       cfg.default_relative, cfg.default_level, cfg.default_level_gate,
                       cfg.default_seen_bound, cfg.default_smoother, cfg.default_regression,
                       cfg.default_linear_bridges)
    with torch.no_grad():
        if cfg.default_smoother:
            _set_linear(gap.smoother_w, gap.smoother_b, *fit_smoother(takes, cfg))
        if cfg.default_regression:
            _set_linear(gap.regression_w, gap.regression_b, *fit_regression(takes, cfg))
    gap_losses = _minibatch_train(gap, x, y, cfg.default_epochs, cfg, "default gap", progress)
    with torch.no_grad():
        g = np.concatenate([gap(torch.from_numpy(x[s:s + 65536])).numpy()
                            for s in range(0, len(x), 65536)])
    nx = np.concatenate([noise_windows(g[a:b]).astype(np.float32) for a, b in spans])
    noise = ResidualNoiseNet(cfg.default_noise_hidden, cfg.default_relative)
    noise_losses = _minibatch_train(noise, nx, y, cfg.default_noise_epochs, cfg, "default noise",
                                    progress)
    log = {"gap_loss": gap_losses, "noise_loss": noise_losses, "windows": int(len(x))}
    if cfg.default_bridge and cfg.default_bridge_curve:
        log["bridge_curve"] = list(fit_bridge_curve(takes, cfg))
    return gap, noise, log


def _set_linear(w: torch.Tensor, b: torch.Tensor, weights: np.ndarray, offset: float) -> None:
    w.copy_(torch.from_numpy(weights.astype(np.float32)))
    b.fill_(offset)


def _jittered_draws(takes: list[Take], cfg: TrainConfig, draws: int, stream: int
                    ) -> Iterator[CorruptTake]:
    """``draws`` jitter-only corruptions of every take (training speeds and jitter range), from
    their own random stream so that fitting does not shift the networks' training data."""
    rng = np.random.default_rng([cfg.seed, stream])
    for take in takes:
        for _ in range(draws):
            fps = _speed(take.fps, cfg, rng)
            sigma = DEFAULT_JITTER_SIGMA * rng.uniform(*JITTER_RANGE)
            yield corrupt(_capped(take, cfg), fps, Corruption(jitter_sigma=sigma), rng)


def ridge(x: np.ndarray, y: np.ndarray, penalty: float) -> tuple[np.ndarray, float]:
    """Least squares ``y ~ x @ w + b`` with an L2 penalty of ``penalty`` per row on ``w``."""
    mx, my = x.mean(axis=0), float(y.mean())
    xc = x - mx
    w = np.linalg.solve(xc.T @ xc + penalty * len(x) * np.eye(x.shape[1]), xc.T @ (y - my))
    return w, my - float(mx @ w)


def fit_smoother(takes: list[Take], cfg: TrainConfig, draws: int = 2) -> tuple[np.ndarray, float]:
    """The fixed-lag linear smoother of :class:`MaskedGapNet`: an elbow's clean value from its own
    jittered window where every tap is known, fitted on jitter-only draws of every take, both
    arms pooled. Measured: it beats every network trained here on jitter (docs/model_experiments.md)."""
    past, xs, ys = cfg.default_past, [], []
    for c in _jittered_draws(takes, cfg, draws, stream=1):
        win = masked_windows(c.raw, past)
        for arm in (0, 1):
            full = win[:, :, 2 + arm].max(axis=1) == 0
            xs.append(win[full, :, arm])
            ys.append(c.clean[full, arm])
    return ridge(np.concatenate(xs), np.concatenate(ys), 1e-3)


def fit_regression(takes: list[Take], cfg: TrainConfig, draws: int = 4) -> tuple[np.ndarray, float]:
    """The out-of-view estimate of :class:`MaskedGapNet`: an elbow from the other elbow's window,
    fitted on jittered takes with that elbow missing all take, both arms pooled (mirror
    symmetry); on walking takes only when ``default_regression_walking`` (and there are any)."""
    chosen = [t for t in takes if t.walking] if cfg.default_regression_walking else []
    xs, ys = [], []
    for c in _jittered_draws(chosen or takes, cfg, draws, stream=2):
        for arm in (0, 1):
            raw = c.raw.copy()
            raw[:, arm] = np.nan
            xs.append(masked_windows(raw, cfg.default_past)[:, :, 1 - arm])
            ys.append(c.clean[:, arm])
    return ridge(np.concatenate(xs), np.concatenate(ys), 1.0)


def fit_bridge_curve(takes: list[Take], cfg: TrainConfig, draws: int = 12) -> tuple[float, ...]:
    """The damping factors of the curved bridges (:func:`mocapfilter.models.windows.bridge_gaps`), one per
    gap-length bin: the least-squares factor on the curve's offset from the line, on corruptions
    drawn as for the default model's training (its gaps, occlusions and speeds), both arms pooled.

    A few gaps with steep ends carry most of a bin's weight, so a bin fitted on few gaps swings
    between 0 and 1 from one draw to the next (measured: docs/model_experiments.md); each factor
    is shrunk toward the straight line by n / (n + ``default_bridge_prior``) for its n gaps. Clipped to
    [0, 1] (from the line to the measured end slopes) and rounded to 3 decimals, the precision
    they are stored with."""
    num, den, gaps = (np.zeros(len(BRIDGE_BINS) + 1) for _ in range(3))
    for raw, clean in _training_draws(takes, cfg, draws, np.random.default_rng([cfg.seed, 3])):
        for arm in (0, 1):
            u, line, offset, bins = bridge_curve_terms(raw[:, arm], cfg.default_bridge)
            np.add.at(num, bins, offset * (clean[u, arm] - line))
            np.add.at(den, bins, offset * offset)
            np.add.at(gaps, bins[np.diff(u, prepend=-2) > 1], 1)  # a run's first sample
    fitted = num / np.maximum(den, 1e-9) * gaps / np.maximum(gaps + cfg.default_bridge_prior, 1)
    return tuple(round(float(d), 3) for d in np.clip(fitted, 0.0, 1.0))


def config_dict(cfg: TrainConfig) -> dict:
    return asdict(cfg) | {"latency_frames": LATENCY}

