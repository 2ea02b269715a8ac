"""The cleaning networks as torch modules (training only; inference runs the ONNX export).

Every network takes and returns degrees: the normalisation is part of the network, so the ONNX files
are self-contained and the runtime needs no side table of constants.

- paper: the source paper's two networks, exactly: gap 18 -> 31 tanh -> 31 tanh -> 1 on linearly
  interpolated input; noise 9 -> 10 tanh -> 1 on 9 adjacent gap outputs. One elbow at a time.
- default: a gap stage that sees a dense window of both elbows (32 frames back, 16 ahead) as the live
  stream allows it (gaps interpolated only where their end is already in view) together with the
  missing-sample mask, and predicts both elbows as a correction of the centre value; then a small
  noise stage on 9 adjacent gap outputs of both elbows, again a correction of the centre.
"""

from __future__ import annotations

import torch
from torch import nn

CENTER = 40.0  # deg: input/output normalisation, (x - CENTER) / SCALE
SCALE = 40.0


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
    both elbows ``(B, 2)`` as the interpolated centre value plus a learned correction.

    ``relative``: the window's values enter relative to each elbow's (interpolated) centre value,
    so the shape of the motion, not the absolute angle, drives the correction (generalises to
    angle ranges not in the training data); ``level`` adds both centre values, normalised, as two
    extra inputs (what a missing arm's angle can be guessed from); ``level_gate``: those two are
    zero unless a centre sample is missing, so a fully seen stream is cleaned by its shape alone.
    """

    def __init__(self, taps: int, past: int, hidden: int = 64, layers: int = 2,
                 relative: bool = True, level: bool = True, level_gate: bool = True) -> None:
        super().__init__()
        self.taps, self.past = taps, past
        self.relative, self.level, self.level_gate = relative, level, level_gate
        inputs = taps * 4 + (2 if relative and level else 0)
        self.body = mlp([inputs, *([hidden] * layers), 2])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values, missing = x[:, :, :2], x[:, :, 2:]
        ref = values[:, self.past:self.past + 1, :]
        if not self.relative:
            features = torch.cat([((values - CENTER) / SCALE).flatten(1), missing.flatten(1)], dim=1)
            return values[:, self.past, :] + self.body(features) * SCALE
        parts = [((values - ref) / REL_SCALE).flatten(1), missing.flatten(1)]
        if self.level:
            level = ((ref - CENTER) / SCALE).flatten(1)
            if self.level_gate:  # shown only where a centre sample is missing (either elbow)
                gone = missing[:, self.past, :]
                level = level * torch.maximum(gone, gone.flip(1))
            parts.append(level)
        return ref.flatten(1) + self.body(torch.cat(parts, dim=1)) * SCALE


class ResidualNoiseNet(nn.Module):
    """9 adjacent gap outputs of both elbows ``(B, 9, 2)`` -> centre + a learned correction
    (``relative``: the inputs taken relative to the centre values)."""

    def __init__(self, hidden: int = 16, relative: bool = True) -> None:
        super().__init__()
        self.relative = relative
        self.body = mlp([18, hidden, 2])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mid = x.shape[1] // 2
        centre = x[:, mid, :]
        if self.relative:
            features = ((x - x[:, mid:mid + 1, :]) / REL_SCALE).flatten(1)
        else:
            features = ((x - CENTER) / SCALE).flatten(1)
        return centre + self.body(features) * SCALE
