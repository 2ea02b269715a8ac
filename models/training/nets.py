"""The cleaning networks as torch modules (training only; inference runs the ONNX export).

Every network takes and returns degrees: the normalisation is part of the network, so the ONNX files
are self-contained and the runtime needs no side table of constants.

- paper: the source paper's two networks, exactly: gap 18 -> 31 tanh -> 31 tanh -> 1 on linearly
  interpolated input; noise 9 -> 10 tanh -> 1 on 9 adjacent gap outputs. One elbow at a time.
- default: a gap stage that sees a dense window of both elbows (32 frames back, 16 ahead) as the live
  stream allows it (gaps interpolated only where their end is already in view) together with the
  missing-sample mask, and predicts both elbows as a correction of the centre value (or, for an
  arm seen all window, a fitted linear smoother; for an arm out of view, a regression on the
  other arm); then a small noise stage on 9 adjacent gap outputs of both elbows, again a
  correction of the centre.
"""

from __future__ import annotations

import torch
from torch import nn

from mocapfilter.models.windows import NEUTRAL_ANGLE

CENTER = 40.0  # deg: input/output normalisation, (x - CENTER) / SCALE
SCALE = 40.0
LEVEL_SCALE = 2.0  # a measured jitter level (deg) enters a network as ln(level) / LEVEL_SCALE
# deg: ... at least this: a sample-exact constant stretch measures 0, and ln(0) made every output
# NaN; far below any level the training sees (its jitter is at least 0.2 deg), so training is
# unchanged by it
LEVEL_FLOOR = 1e-3
BANK_BASE = 0.25  # deg: the smoother bank's levels are BANK_BASE x 2^k, k = 0 .. bank - 1


def level_features(level: torch.Tensor) -> torch.Tensor:
    """``(B, 2)`` measured levels (deg) -> the two network inputs."""
    return torch.log(torch.clamp(level, min=LEVEL_FLOOR)) / LEVEL_SCALE


def bank_weights(level: torch.Tensor, bank: int) -> torch.Tensor:
    """``(B, 2)`` levels -> ``(B, 2, bank)``: each arm's weights on the smoother bank, linear in
    log2(level / BANK_BASE) between the two nearest members (all on the end member beyond)."""
    t = torch.clamp(torch.log2(level / BANK_BASE), 0.0, bank - 1.0)
    k = torch.arange(bank, dtype=level.dtype)
    return torch.relu(1.0 - torch.abs(t.unsqueeze(-1) - k))


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with tanh between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class PaperGapNet(nn.Module):
    """18 interpolated samples (9 target elbow, 9 opposite, spaced 4 frames) -> the target elbow."""

    def __init__(self) -> None:
        super().__init__()
        self.body = mlp([18, 31, 31, 1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body((x - CENTER) / SCALE) * SCALE + CENTER


class PaperNoiseNet(nn.Module):
    """9 adjacent gap-network outputs -> the clean centre value."""

    def __init__(self) -> None:
        super().__init__()
        self.body = mlp([9, 10, 1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body((x - CENTER) / SCALE) * SCALE + CENTER


REL_SCALE = 20.0  # deg: scale of window samples taken relative to the centre value


class MaskedGapNet(nn.Module):
    """Window ``(B, T, 4)``: both elbows bounded-interpolated (deg) and their missing masks ->
    both elbows ``(B, 2)`` as a base estimate plus a learned correction.

    ``relative``: the window's values enter relative to each elbow's (interpolated) centre value,
    so the shape of the motion, not the absolute angle, drives the correction (generalises to
    angle ranges not in the training data); ``level`` adds both centre values, normalised, as two
    extra inputs (what a missing arm's angle can be guessed from); ``level_gate``: those two are
    zero unless a centre sample is missing, so a fully seen stream is cleaned by its shape alone.
    ``seen_bound`` (deg, 0 = none): where the centre sample itself was seen, the correction is
    squashed to at most that (``bound * tanh(d / bound)``): a seen sample is smoothed, not moved.

    Two classical estimates replace the network where one is known to do better (weights fitted
    in closed form at training time, :func:`~mocapfilter.models.training.train.fit_smoother` and
    ``fit_regression``):
    ``smoother``: an arm known at every tap of the window is a fixed-lag linear smoother of its
    own window (the least-squares optimum for jitter; the network only loses against it there);
    ``regression``: an arm with no sample in reach at all (out of view for longer than the window
    and the hold reach) while the other arm is in view is a linear regression on the other arm's
    window (the paper's Fig. 7 case, where the network alone guesses badly). ``linear_bridges``:
    a missing centre sample whose gap ends within the window keeps its linear interpolation.

    The measured jitter level of both arms (``noise.levels``, deg) may enter too:
    ``jitter_input`` adds it to the MLP's inputs (:func:`level_features`), and ``bank`` > 1 makes
    the smoother a bank of that many fixed-lag smoothers, fitted for levels BANK_BASE x 2^k and
    blended by each arm's level (:func:`bank_weights`). Either makes ``level`` a second input.
    ``bound_level`` (> 0): the seen bound grows with the measured level, to at least that many
    levels (a noisy seen sample may need a larger correction).
    ``smoother_seen``: the smoother is the base wherever the centre sample was seen (its window's
    missing taps filled as the window reads them), the network's bounded correction on top; an
    arm known at every tap is the smoother alone.
    """

    def __init__(self, taps: int, past: int, hidden: int = 64, layers: int = 2,
                 relative: bool = True, level: bool = True, level_gate: bool = True,
                 seen_bound: float = 0.0, smoother: bool = False, regression: bool = False,
                 linear_bridges: bool = False, jitter_input: bool = False, bank: int = 1,
                 smoother_seen: bool = False, bound_level: float = 0.0) -> None:
        super().__init__()
        self.smoother_seen, self.bound_level = smoother_seen, float(bound_level)
        self.linear_bridges = linear_bridges
        self.taps, self.past = taps, past
        self.relative, self.level, self.level_gate = relative, level, level_gate
        self.seen_bound, self.smoother, self.regression = float(seen_bound), smoother, regression
        self.jitter_input, self.bank = jitter_input, int(bank)
        inputs = taps * 4 + (2 if relative and level else 0) + (2 if jitter_input else 0)
        self.body = mlp([inputs, *([hidden] * layers), 2])
        self.register_buffer("smoother_w", torch.zeros(self.bank, taps))  # per member, over taps
        self.register_buffer("smoother_b", torch.zeros(self.bank))  # and an offset (deg)
        self.register_buffer("regression_w", torch.zeros(taps))
        self.register_buffer("regression_b", torch.zeros(()))

    @property
    def uses_level(self) -> bool:
        return self.jitter_input or self.bank > 1 or self.bound_level > 0

    def forward(self, x: torch.Tensor, jitter: torch.Tensor | None = None) -> torch.Tensor:
        values, missing = x[:, :, :2], x[:, :, 2:]
        centre, gone = values[:, self.past, :], missing[:, self.past, :]  # gone: centre missing
        if self.relative:
            ref = values[:, self.past:self.past + 1, :]
            parts = [((values - ref) / REL_SCALE).flatten(1), missing.flatten(1)]
            if self.level:
                level = ((ref - CENTER) / SCALE).flatten(1)
                if self.level_gate:  # shown only where a centre sample is missing (either elbow)
                    level = level * torch.maximum(gone, gone.flip(1))
                parts.append(level)
            features = torch.cat(parts, dim=1)
        else:
            features = torch.cat([((values - CENTER) / SCALE).flatten(1), missing.flatten(1)], dim=1)
        if self.jitter_input:
            features = torch.cat([features, level_features(jitter)], dim=1)
        delta = self.body(features) * SCALE
        if self.seen_bound > 0:
            b = self.seen_bound
            if self.bound_level:  # at least this many measured levels
                b = torch.clamp(jitter * self.bound_level, min=self.seen_bound)
            delta = gone * delta + (1.0 - gone) * b * torch.tanh(delta / b)
        if self.linear_bridges:  # a missing centre with a known tap after it: interpolated
            delta = delta * (1.0 - gone * (1.0 - missing[:, self.past + 1:, :].amin(dim=1)))
        base = centre
        if self.smoother:
            full = 1.0 - missing.amax(dim=1)  # (B, 2): 1 where an arm is known at every tap
            members = values.transpose(1, 2) @ self.smoother_w.T + self.smoother_b  # (B, 2, bank)
            weights = bank_weights(jitter, self.bank) if self.bank > 1 else 1.0
            est = (members * weights).sum(-1)
            # the smoother's estimate is the base there, or (smoother_seen) at any seen centre,
            # with the network's bounded correction where the window is not all known
            based = torch.maximum(full, 1.0 - gone) if self.smoother_seen else full
            base = base + based * (est - base)
            delta = delta * (1.0 - full)
        if self.regression:
            out = out_of_view(missing, centre)
            est = values.flip(2).transpose(1, 2) @ self.regression_w + self.regression_b
            base = base + out * (est - base)
            delta = delta * (1.0 - out)
        return base + delta


def out_of_view(missing: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """``(B, 2)``: 1 where an arm has no sample in reach at all while the other arm has.

    No known tap means no valid sample in the window; a window without one reads a value held
    from before it, or NEUTRAL_ANGLE when there is none in reach either (windows._bounded).
    """
    none = missing.amin(dim=1) * ((centre - NEUTRAL_ANGLE).abs() < 1e-6)
    return none * (1.0 - none.flip(1))


class ResidualNoiseNet(nn.Module):
    """9 adjacent gap outputs of both elbows ``(B, 9, 2)`` -> centre + a learned correction
    (``relative``: the inputs taken relative to the centre values; ``jitter_input``: both arms'
    measured jitter levels as two more inputs). ``bank`` > 0: the base is not the centre value
    but a bank of that many linear filters of each arm's own 9 gap outputs, blended by the
    arm's level (fitted in closed form, :func:`~mocapfilter.models.training.train.fit_noise_bank`),
    and the correction starts at zero."""

    def __init__(self, hidden: int = 16, relative: bool = True, jitter_input: bool = False,
                 bank: int = 0) -> None:
        super().__init__()
        self.relative, self.jitter_input, self.bank = relative, jitter_input, int(bank)
        self.body = mlp([18 + (2 if jitter_input else 0), hidden, 2])
        self.register_buffer("filter_w", torch.zeros(max(self.bank, 1), 9))
        self.register_buffer("filter_b", torch.zeros(max(self.bank, 1)))
        if self.bank:
            with torch.no_grad():
                self.body[-1].weight.zero_()
                self.body[-1].bias.zero_()

    @property
    def uses_level(self) -> bool:
        return self.jitter_input or self.bank > 1

    def base(self, x: torch.Tensor, jitter: torch.Tensor | None) -> torch.Tensor:
        """``(B, 2)``: the centre values, or the level-blended linear filters of them."""
        if not self.bank:
            return x[:, x.shape[1] // 2, :]
        members = x.transpose(1, 2) @ self.filter_w.T + self.filter_b  # (B, 2, bank)
        weights = bank_weights(jitter, self.bank) if self.bank > 1 else 1.0
        return (members * weights).sum(-1)

    def forward(self, x: torch.Tensor, jitter: torch.Tensor | None = None) -> torch.Tensor:
        mid = x.shape[1] // 2
        if self.relative:
            features = ((x - x[:, mid:mid + 1, :]) / REL_SCALE).flatten(1)
        else:
            features = ((x - CENTER) / SCALE).flatten(1)
        if self.jitter_input:
            features = torch.cat([features, level_features(jitter)], dim=1)
        return self.base(x, jitter) + self.body(features) * SCALE
