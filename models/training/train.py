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

import math
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace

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
from mocapfilter.models.noise import SPIKE_DELAY, measured
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.nets import (
    MaskedGapNet,
    PaperGapNet,
    PaperNoiseNet,
    ResidualNoiseNet,
    bank_weights,
)
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.scg import scg
from mocapfilter.models.windows import (
    GAP_LOOKAHEAD,
    LATENCY,
    NOISE_HALF,
    PAPER_STRIDE,
    PAPER_TAPS,
    bridge_curve_terms,
    curve_sizes,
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
    default_regression_narrow: bool = True  # ... and on the narrow jitter (0.3-1.2 deg) even with
    # the noise spread: fitted on the spread, it was worse at every level (sixth round)
    default_linear_bridges: bool = True  # a gap whose end is in the window stays interpolated
    default_bridge: int = 20  # frames: a gap ending within this many is output interpolated (<= 20)
    default_bridge_curve: bool = True  # ... on a fitted curve through the gap's end slopes, not a line
    default_bridge_prior: int = 50  # gaps: a curve bin fitted on this many keeps half its fitted bend
    # Noise adaptivity (issue 11; models/noise.py, docs/model_experiments.md, sixth round for the
    # choice of these defaults):
    default_noise_spread: bool = True  # train on a spread of jitter (log-uniform 0.2-6 deg,
    # heavy tails, spikes, wobble, a level changing within the take), not one Gaussian size
    default_despike: bool = True  # reject outlier spikes before the gap stage (2 frames of delay)
    default_jitter_input: bool = True  # the measured levels as inputs of both networks
    default_bank: int = 6  # > 1: this many fixed-lag smoothers, blended by the measured level
    default_bridge_levels: bool = True  # the bridges' damping factors per jitter level too
    default_smoother_seen: bool = True  # the smoother is the gap stage's base at any seen centre
    default_bound_level: float = 0.0  # > 0: the seen bound is at least this many measured levels
    default_noise_gate: bool = True  # the noise stage only where the centre sample is missing
    default_kalman: bool = True  # ... and a seen sample is the level-driven fixed-lag Kalman
    # smoother's estimate (models/kalman.py; its q fitted on the training takes, kalman_fit.py)
    default_noise_bank: int = 6  # > 0: the noise stage's base is this many linear filters of the
    # gap outputs blended by the level (not the centre value), its network a correction of it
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


def random_corruption(take_fps: float, rng: np.random.Generator, spread: bool = False
                      ) -> Corruption:
    """One draw from the default model's training mix of jitter and the paper's gaps (with
    ``spread``, the jitter of :func:`random_noise`)."""
    scale = take_fps / PAPER_FPS
    gap_max = int(round(rng.uniform(0, 100) * scale))
    placement = rng.choice(np.array([None, "top", "middle", "bottom"], dtype=object))
    noise = random_noise(rng) if spread else \
        Corruption(jitter_sigma=DEFAULT_JITTER_SIGMA * rng.uniform(*JITTER_RANGE))
    return replace(noise, gap_start_prob=source_start_prob(rng.uniform(0.0, 0.10), take_fps),
                   gap_mean=gap_max / 3.0, gap_max=gap_max, placement=placement)


SPREAD_SIGMA = (0.2, 6.0)  # deg: the spread's jitter level, log-uniform
SPREAD_SHARE = 0.35  # the share of draws with each of: heavy tails, spikes, wobble, a changing level


def random_noise(rng: np.random.Generator) -> Corruption:
    """A jitter recipe from the training spread: a level log-uniform in SPREAD_SIGMA, and each
    with chance SPREAD_SHARE, Student-t tails (2-6 degrees of freedom), spikes (0.5-3 % of the
    frames, 10-40 deg), a slow wobble (up to 0.5 deg RMS), a level changing in segments of 1-5 s
    by up to 1.5-4x."""
    sigma = math.exp(rng.uniform(*map(math.log, SPREAD_SIGMA)))  # math: see _speed
    on = rng.uniform(size=4) < SPREAD_SHARE
    values = rng.uniform(size=6)  # drawn whatever is on, so one choice does not shift the others
    return Corruption(jitter_sigma=sigma,
                      tail_df=float(2.0 + 4.0 * values[0]) if on[0] else 0.0,
                      spike_prob=float(0.005 + 0.025 * values[1]) if on[1] else 0.0,
                      spike_deg=float(10.0 + 30.0 * values[2]),
                      wobble_deg=float(0.5 * values[3]) if on[2] else 0.0,
                      change_s=float(1.0 + 4.0 * values[4]) if on[3] else 0.0,
                      change_ratio=float(1.5 + 2.5 * values[5]))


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
        # math, not numpy: numpy has its own exp and log loops on AVX-512 CPUs (glibc's elsewhere)
        fps *= math.exp(rng.uniform(math.log(cfg.default_speed_min), math.log(cfg.default_speed_max)))
    return fps


def measures(cfg: TrainConfig) -> bool:
    """Whether the default model of ``cfg`` measures the jitter levels (CleaningModel.measures)."""
    return cfg.default_despike or cfg.default_jitter_input or cfg.default_bank > 1


def delay(cfg: TrainConfig) -> int:
    """Frames the despiking of ``cfg``'s default model holds a raw frame back."""
    return SPIKE_DELAY if cfg.default_despike else 0


def stage_stream(raw: np.ndarray, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """What the default model's stages see of ``raw`` (n, 2): the (despiked) stream, and each gap
    row's measured level (ones when the model measures none), as CleaningModel.prepared."""
    if not measures(cfg):
        return raw, np.ones(np.shape(raw))
    return measured(raw, cfg.default_despike, GAP_LOOKAHEAD)


def default_training_set(takes: list[Take], cfg: TrainConfig
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Windows ``(N, past+1+lookahead, 4)`` of corrupted input, their rows' levels ``(N, 2)``,
    clean targets ``(N, 2)``, and the [start, end) row range of every corrupted take (the noise
    stage needs whole takes)."""
    xs, levels, ys, spans = [], [], [], []
    row = 0
    lookahead = GAP_LOOKAHEAD - delay(cfg)
    for raw, clean in _training_draws(takes, cfg, cfg.default_draws, _seeded(cfg.seed)):
        for flip in (False, True):  # left/right mirror: the model must treat both alike
            r, y = (raw[:, ::-1], clean[:, ::-1]) if flip else (raw, clean)
            stream, level = stage_stream(np.ascontiguousarray(r), cfg)
            xs.append(masked_windows(stream, cfg.default_past, lookahead).astype(np.float32))
            levels.append(level.astype(np.float32))
            ys.append(y.astype(np.float32))
            spans.append((row, row + len(y)))
            row += len(y)
    return np.concatenate(xs), np.concatenate(levels), np.concatenate(ys), spans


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
            c = corrupt(clean_src, fps, random_corruption(fps, rng, cfg.default_noise_spread), rng)
            yield occlude(c.raw, rng, cfg.default_arm_missing, cfg.default_occlusion), c.clean


def _minibatch_train(net: nn.Module, x: np.ndarray, level: np.ndarray, y: np.ndarray, epochs: int,
                     cfg: TrainConfig, label: str, progress: bool) -> list[float]:
    """Adam with a cosine learning-rate decay; returns the mean loss of every epoch."""
    generator = torch.Generator().manual_seed(cfg.seed)
    xt, lt, yt = torch.from_numpy(x), torch.from_numpy(level), torch.from_numpy(y)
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
            loss = nn.functional.smooth_l1_loss(net(xt[index], lt[index]), yt[index], beta=1.0)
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
    x, level, y, spans = default_training_set(takes, cfg)
    taps = cfg.default_past + 1 + GAP_LOOKAHEAD - delay(cfg)
    gap = MaskedGapNet(taps, cfg.default_past, cfg.default_hidden, cfg.default_layers,
                       cfg.default_relative, cfg.default_level, cfg.default_level_gate,
                       cfg.default_seen_bound, cfg.default_smoother, cfg.default_regression,
                       cfg.default_linear_bridges, cfg.default_jitter_input, cfg.default_bank,
                       cfg.default_smoother_seen, cfg.default_bound_level)
    with torch.no_grad():
        if cfg.default_smoother:
            _set_linear(gap.smoother_w, gap.smoother_b, *fit_smoother(takes, cfg))
        if cfg.default_regression:
            _set_linear(gap.regression_w, gap.regression_b, *fit_regression(takes, cfg))
    gap_losses = _minibatch_train(gap, x, level, y, cfg.default_epochs, cfg, "default gap",
                                  progress)
    with torch.no_grad():
        g = np.concatenate([gap(torch.from_numpy(x[s:s + 65536]),
                                torch.from_numpy(level[s:s + 65536])).numpy()
                            for s in range(0, len(x), 65536)])
    nx = np.concatenate([noise_windows(g[a:b]).astype(np.float32) for a, b in spans])
    noise = ResidualNoiseNet(cfg.default_noise_hidden, cfg.default_relative,
                             cfg.default_jitter_input, cfg.default_noise_bank)
    rows = np.flatnonzero(x[:, cfg.default_past, 2:].max(axis=1) > 0) if cfg.default_noise_gate \
        else np.arange(len(x))  # gated: it cleans only the rows with a missing centre
    nx, level, y = nx[rows], level[rows], y[rows]
    if cfg.default_noise_bank:  # both arms pooled, each with its own level
        fit = fit_bank(np.concatenate([nx[:, :, 0], nx[:, :, 1]]).astype(np.float64),
                       np.concatenate([level[:, 0], level[:, 1]]).astype(np.float64),
                       np.concatenate([y[:, 0], y[:, 1]]).astype(np.float64),
                       cfg.default_noise_bank, centre=NOISE_HALF)
        with torch.no_grad():
            _set_linear(noise.filter_w, noise.filter_b, *fit)
    noise_losses = _minibatch_train(noise, nx, level, y, cfg.default_noise_epochs, cfg,
                                    "default noise", progress)
    log = {"gap_loss": gap_losses, "noise_loss": noise_losses, "windows": int(len(x))}
    if cfg.default_bridge and cfg.default_bridge_curve:
        log["bridge_curve"] = list(fit_bridge_curve(takes, cfg))
    if kalman_on(cfg):
        from mocapfilter.models.training.kalman_fit import fit_q
        log["kalman_q"], log["kalman_scores"] = fit_q(takes, max_frames=cfg.max_frames_per_take)
    return gap, noise, log


def kalman_on(cfg: TrainConfig) -> bool:
    """Whether the default model estimates its seen samples with the Kalman smoother (it needs
    the noise gate and the despiking: models/inference.py)."""
    return cfg.default_kalman and cfg.default_noise_gate and cfg.default_despike


def _set_linear(w: torch.Tensor, b: torch.Tensor, weights: np.ndarray,
                offset: float | np.ndarray) -> None:
    w.copy_(torch.from_numpy(np.asarray(weights, dtype=np.float32).reshape(w.shape)))
    b.copy_(torch.from_numpy(np.asarray(offset, dtype=np.float32).reshape(b.shape)))


def _jittered_draws(takes: list[Take], cfg: TrainConfig, draws: int, stream: int,
                    spread: bool | None = None) -> Iterator[CorruptTake]:
    """``draws`` jitter-only corruptions of every take (training speeds and jitter range or
    spread; ``spread`` overrides ``cfg.default_noise_spread``), from their own random stream so
    that fitting does not shift the networks' data."""
    rng = np.random.default_rng([cfg.seed, stream])
    spread = cfg.default_noise_spread if spread is None else spread
    for take in takes:
        for _ in range(draws):
            fps = _speed(take.fps, cfg, rng)
            noise = random_noise(rng) if spread else \
                Corruption(jitter_sigma=DEFAULT_JITTER_SIGMA * rng.uniform(*JITTER_RANGE))
            yield corrupt(_capped(take, cfg), fps, noise, rng)


def _f64(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))


def _weighted_solve(a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor | None,
                    penalty: float) -> torch.Tensor:
    """``c`` minimising sum w (b - a c)^2 + ``penalty`` sum(w) |c|^2 (w = ``weight``, or ones).

    In torch, not numpy: torch's BLAS and LAPACK (MKL) run on the code path `mocapfilter train`
    pins, while numpy's OpenBLAS picks its kernels and threads per CPU, which changed the fitted
    weights' last bits (docs/model_experiments.md, "Reproducible training")."""
    aw = a if weight is None else weight[:, None] * a
    total = len(a) if weight is None else float(weight.sum())
    eye = torch.eye(a.shape[1], dtype=torch.float64)
    return torch.linalg.solve(aw.T @ a + penalty * total * eye, aw.T @ b)


def ridge(x: np.ndarray, y: np.ndarray, penalty: float, weight: np.ndarray | None = None
          ) -> tuple[np.ndarray, float]:
    """Least squares ``y ~ x @ w + b`` with an L2 penalty of ``penalty`` per row on ``w``
    (``weight``: per-row weights, the penalty per unit of weight)."""
    xt, yt = _f64(x), _f64(y)
    wt = None if weight is None else _f64(weight)
    mx = xt.mean(dim=0) if wt is None else wt @ xt / wt.sum()
    my = yt.mean() if wt is None else wt @ yt / wt.sum()
    w = _weighted_solve(xt - mx, yt - my, wt, penalty)
    return w.numpy(), float(my - mx @ w)


def fit_smoother(takes: list[Take], cfg: TrainConfig, draws: int = 2
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The fixed-lag linear smoother of :class:`MaskedGapNet`: an elbow's clean value from its own
    jittered window where every tap is known, fitted on jitter-only draws of every take, both
    arms pooled. Measured: it beats every network trained here on jitter (docs/model_experiments.md).
    With ``default_bank`` > 1, a bank of smoothers blended by the arm's measured level
    (:func:`fit_bank`). Returns the weights ``(bank, taps)`` and offsets ``(bank,)``."""
    past, lookahead, xs, ws, ys = cfg.default_past, GAP_LOOKAHEAD - delay(cfg), [], [], []
    for c in _jittered_draws(takes, cfg, draws, stream=1):
        stream, level = stage_stream(c.raw, cfg)
        win = masked_windows(stream, past, lookahead)
        for arm in (0, 1):
            full = win[:, :, 2 + arm].max(axis=1) == 0
            xs.append(win[full, :, arm])
            ws.append(level[full, arm:arm + 1])  # the arm's own level
            ys.append(c.clean[full, arm])
    return fit_bank(np.concatenate(xs), np.concatenate(ws)[:, 0], np.concatenate(ys),
                    cfg.default_bank)


BANK_MIN_WEIGHT = 500.0  # windows (summed blend weight) a bank member is fitted on


def fit_bank(x: np.ndarray, level: np.ndarray, y: np.ndarray, bank: int,
             centre: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A bank of ``bank`` linear filters ``y ~ x @ w_k + b_k`` blended by ``level`` ``(n,)``
    (nets.bank_weights): member k fitted by ridge regression on the rows weighted by its blend
    weight (those measured within a factor 2 of its level); a member the data hardly reaches
    (summed weight under BANK_MIN_WEIGHT) is the pooled fit. With ``centre`` (a tap), every
    filter keeps the level (weights summing to 1, no offset: fitted on the taps' differences
    from it), so rows whose inputs are poor guesses cannot pull the output toward a mean.
    Returns ``(bank, taps)``, ``(bank,)``."""
    weights = [None] + [bank_weights(torch.from_numpy(level[:, None]), bank)[:, 0, k].numpy()
                        for k in range(bank if bank > 1 else 0)]
    fits = []
    for weight in weights:
        if weight is not None and weight.sum() < BANK_MIN_WEIGHT:
            fits.append(fits[0])
        elif centre is None:
            fits.append(ridge(x, y, 1e-3, weight))
        else:
            others = np.delete(np.arange(x.shape[1]), centre)
            d = x[:, others] - x[:, centre:centre + 1]
            rest = _weighted_solve(_f64(d), _f64(y - x[:, centre]),
                                   None if weight is None else _f64(weight), 1e-3).numpy()
            fits.append((np.insert(rest, centre, 1.0 - rest.sum()), 0.0))
    members = fits[1:] or fits
    return np.stack([m[0] for m in members]), np.array([m[1] for m in members])


def fit_regression(takes: list[Take], cfg: TrainConfig, draws: int = 4) -> tuple[np.ndarray, float]:
    """The out-of-view estimate of :class:`MaskedGapNet`: an elbow from the other elbow's window,
    fitted on jittered takes with that elbow missing all take, both arms pooled (mirror
    symmetry); on walking takes only when ``default_regression_walking`` (and there are any); on
    the narrow jitter when ``default_regression_narrow``: the other arm's 47 taps average the
    jitter out, while the spread's tails, spikes and wobble pull a least-squares fit off."""
    chosen = [t for t in takes if t.walking] if cfg.default_regression_walking else []
    xs, ys = [], []
    lookahead = GAP_LOOKAHEAD - delay(cfg)
    spread = cfg.default_noise_spread and not cfg.default_regression_narrow
    for c in _jittered_draws(chosen or takes, cfg, draws, stream=2, spread=spread):
        for arm in (0, 1):
            raw = c.raw.copy()
            raw[:, arm] = np.nan
            stream = stage_stream(raw, cfg)[0]
            xs.append(masked_windows(stream, cfg.default_past, lookahead)[:, :, 1 - arm])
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
    per_gap, per_level = curve_sizes()
    by_level = cfg.default_bridge_levels and measures(cfg)
    num, den, gaps = (np.zeros(per_level if by_level else per_gap) for _ in range(3))
    for raw, clean in _training_draws(takes, cfg, draws, np.random.default_rng([cfg.seed, 3])):
        stream, level = stage_stream(raw, cfg)
        for arm in (0, 1):
            u, line, offset, bins = bridge_curve_terms(stream[:, arm], cfg.default_bridge - delay(cfg),
                                                       level[:, arm] if by_level else None)
            np.add.at(num, bins, offset * (clean[u, arm] - line))
            np.add.at(den, bins, offset * offset)
            np.add.at(gaps, bins[np.diff(u, prepend=-2) > 1], 1)  # a run's first sample
    fitted = num / np.maximum(den, 1e-9) * gaps / np.maximum(gaps + cfg.default_bridge_prior, 1)
    return tuple(round(float(d), 3) for d in np.clip(fitted, 0.0, 1.0))


def config_dict(cfg: TrainConfig) -> dict:
    return asdict(cfg) | {"latency_frames": LATENCY}

