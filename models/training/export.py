"""ONNX export of the cleaning networks, written node by node from the trained weights.

The graphs are tiny (Gemm, Tanh, and a few elementwise ops), so building them directly with
``onnx.helper`` is exact, deterministic and independent of torch's exporter versions. Metadata
properties record what the runtime needs: the stage, the window layout and the model's name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from mocapfilter.models.training.nets import (
    BANK_BASE,
    CENTER,
    LEVEL_FLOOR,
    LEVEL_SCALE,
    REL_SCALE,
    SCALE,
    MaskedGapNet,
    PaperGapNet,
    PaperNoiseNet,
    ResidualNoiseNet,
)
from mocapfilter.models.windows import NEUTRAL_ANGLE

OPSET = 17
# The exported graphs compute in float64: float32 has a spacing of 1.5e-5 deg above 128 deg, so
# the same frame computed in a batch of one (live) and of thousands (batch cleaning) could differ by
# more than the 1e-5 deg the streaming cleaner promises. The graphs are tiny; doubles cost little.
DTYPE, ONNX_DTYPE = np.float64, TensorProto.DOUBLE


class _Graph:
    """Accumulates nodes and initialisers with unique names."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self.count = 0

    def name(self, base: str) -> str:
        self.count += 1
        return f"{base}_{self.count}"

    def const(self, value: np.ndarray | float, base: str = "c") -> str:
        name = self.name(base)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=DTYPE), name))
        return name

    def op(self, op_type: str, inputs: list[str], base: str | None = None, **attrs) -> str:
        out = self.name(base or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out

    def index(self, index: int | list[int]) -> str:
        """An int64 constant (Gather indices, reduction axes)."""
        name = self.name("index")
        self.inits.append(numpy_helper.from_array(np.array(index, dtype=np.int64), name))
        return name

    def gather(self, x: str, index: int | list[int]) -> str:
        """``x[:, index]`` (axis 1); a one-element list keeps the axis."""
        return self.op("Gather", [x, self.index(index)], axis=1)

    def normalise(self, x: str) -> str:
        return self.op("Div", [self.op("Sub", [x, self.const(CENTER)]), self.const(SCALE)])

    def level_features(self) -> str:
        """:func:`~mocapfilter.models.training.nets.level_features` of the ``level`` input."""
        floored = self.op("Max", ["level", self.const(LEVEL_FLOOR)])
        return self.op("Div", [self.op("Log", [floored]), self.const(LEVEL_SCALE)])

    def blend(self, members: str, bank: int) -> str:
        """``(B, 2 bank)`` members (arm-major) -> ``(B, 2)`` blended by each arm's level, as
        :func:`~mocapfilter.models.training.nets.bank_weights`."""
        members = self.op("Reshape", [members, self.index([-1, 2, bank])])
        t = self.op("Div", [self.op("Log", [self.op("Div", ["level", self.const(BANK_BASE)])]),
                            self.const(np.log(2.0))])
        t = self.op("Unsqueeze", [self.op("Clip", [t, self.const(0.0), self.const(bank - 1.0)]),
                                  self.index([2])])
        grid = self.const(np.arange(bank, dtype=np.float64))
        weights = self.op("Relu", [self.op("Sub", [self.const(1.0), self.op(
            "Abs", [self.op("Sub", [t, grid])])])])
        return self.op("ReduceSum", [self.op("Mul", [members, weights]), self.index([2])],
                       keepdims=0)

    def first_layer(self, x: str, layer: nn.Linear, columns: int) -> str:
        """``layer`` on ``x`` (its first ``columns`` inputs) and the level features (the rest)."""
        w = layer.weight.detach().cpu().double().numpy()
        b = layer.bias.detach().cpu().double().numpy()
        pre = self.op("Gemm", [x, self.const(w[:, :columns], "w"), self.const(b, "b")], transB=1)
        return self.op("Add", [pre, self.op("MatMul", [self.level_features(),
                                                        self.const(w[:, columns:].T, "w")])])

    def mlp(self, x: str, body: nn.Sequential) -> str:
        for layer in body:
            if isinstance(layer, nn.Linear):
                w = layer.weight.detach().cpu().double().numpy()
                b = layer.bias.detach().cpu().double().numpy()
                x = self.op("Gemm", [x, self.const(w, "w"), self.const(b, "b")], transB=1)
            elif isinstance(layer, nn.Tanh):
                x = self.op("Tanh", [x])
            else:
                raise TypeError(f"cannot export layer {layer!r}")
        return x


def to_onnx(net: nn.Module, metadata: dict[str, str]) -> onnx.ModelProto:
    """The ONNX model of one network: input ``x``, output ``y``, both in degrees."""
    g = _Graph()
    if isinstance(net, PaperGapNet | PaperNoiseNet):
        features = net.body[0].in_features
        x_info = helper.make_tensor_value_info("x", ONNX_DTYPE, ["batch", features])
        hidden = g.mlp(g.normalise("x"), net.body)
        y = g.op("Add", [g.op("Mul", [hidden, g.const(SCALE)]), g.const(CENTER)])
        outputs = 1
    elif isinstance(net, MaskedGapNet):
        x_info = helper.make_tensor_value_info("x", ONNX_DTYPE, ["batch", net.taps, 4])
        y = _masked_gap(g, net)
        outputs = 2
    elif isinstance(net, ResidualNoiseNet):
        x_info = helper.make_tensor_value_info("x", ONNX_DTYPE, ["batch", 9, 2])
        centre = g.gather("x", 4) if not net.bank else _noise_bank(g, net)
        if net.relative:
            rel = g.op("Div", [g.op("Sub", ["x", g.gather("x", [4])]), g.const(REL_SCALE)])
            flat = g.op("Flatten", [rel], axis=1)
        else:
            flat = g.op("Flatten", [g.normalise("x")], axis=1)
        if net.jitter_input:
            hidden = g.mlp(g.first_layer(flat, net.body[0], 18), net.body[1:])
        else:
            hidden = g.mlp(flat, net.body)
        y = g.op("Add", [centre, g.op("Mul", [hidden, g.const(SCALE)])])
        outputs = 2
    else:
        raise TypeError(f"no ONNX export for {type(net).__name__}")
    g.nodes.append(helper.make_node("Identity", [y], ["y"]))
    y_info = helper.make_tensor_value_info("y", ONNX_DTYPE, ["batch", outputs])
    inputs = [x_info]
    if getattr(net, "uses_level", False):  # each arm's measured jitter level (deg)
        inputs.append(helper.make_tensor_value_info("level", ONNX_DTYPE, ["batch", 2]))
    graph = helper.make_graph(g.nodes, type(net).__name__, inputs, [y_info], g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mocapfilter")
    model.ir_version = 8
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    return model


def _masked_gap(g: _Graph, net: MaskedGapNet) -> str:
    """:class:`MaskedGapNet` as graph nodes, arranged for speed, the same function.

    The flattened window ``x`` (tap t, channel c at column 4t + c: left value, right value, left
    missing, right missing) enters two Gemms: the MLP's first layer with the relative transform
    folded into its weights (``W (v - ref) / s = (W / s) v - ref * sum(W / s)``), and one small
    Gemm that reads off the centre values and masks, counts the missing taps and computes the
    fitted estimates. The straightforward graph (Split, Sub, Div, Concat over ``(B, T, 2)``
    tensors, reductions over the window) cost batch cleaning 10-40 % of its speed and a live row
    30 us (measured: ``bench/bench_models.py``).
    """
    taps, past, bank = net.taps, net.past, net.bank
    xf = g.op("Flatten", ["x"], axis=1)  # (B, 4T)
    # columns: centre 0-1, gone 2-3, smoother members (arm-major, bank each), regression 2,
    # missing taps 2, missing taps after the centre 2
    s0, r0 = 4, 4 + 2 * bank
    n0 = r0 + 2
    aux_w = np.zeros((4 * taps, n0 + 4))
    aux_b = np.zeros(n0 + 4)
    sw = net.smoother_w.detach().cpu().double().numpy()  # (bank, T)
    sb = net.smoother_b.detach().cpu().double().numpy()
    rw = net.regression_w.detach().cpu().double().numpy()
    for a in (0, 1):
        aux_w[4 * past + a, a] = 1.0  # centre value
        aux_w[4 * past + 2 + a, 2 + a] = 1.0  # centre missing
        aux_w[2 + a::4, n0 + a] = 1.0  # missing taps in the window
        aux_w[4 * (past + 1) + 2 + a::4, n0 + 2 + a] = 1.0  # ... after the centre
        for k in range(bank):  # smoother: each arm from its own taps
            aux_w[a::4, s0 + a * bank + k] = sw[k]
            aux_b[s0 + a * bank + k] = sb[k]
    aux_w[1::4, r0], aux_w[0::4, r0 + 1] = rw, rw  # regression: each arm from the other's taps
    aux_b[r0:r0 + 2] = float(net.regression_b)
    aux = g.op("Gemm", [xf, g.const(aux_w, "aux_w"), g.const(aux_b, "aux_b")])
    names = [g.name(n) for n in ("centre", "gone", "smooth", "regress", "n_all", "n_after")]
    g.nodes.append(helper.make_node("Split", [aux, g.index([2, 2, 2 * bank, 2, 2, 2])], names,
                                    axis=1))
    centre, gone = names[0], names[1]
    if bank > 1:  # blend the members by each arm's level: nets.bank_weights
        names[2] = g.blend(names[2], bank)

    first = net.body[0]
    w1 = first.weight.detach().cpu().double().numpy()  # (H, 4T [+ 2])
    b1 = first.bias.detach().cpu().double().numpy().copy()
    wx = np.zeros((4 * taps, w1.shape[0]))
    value_cols = w1[:, :2 * taps].T  # (2T, H): tap t, arm a at row 2t + a
    scale = REL_SCALE if net.relative else SCALE
    for a in (0, 1):
        wx[a::4] = value_cols[a::2] / scale
        wx[2 + a::4] = w1[:, 2 * taps + a:4 * taps:2].T
    if net.relative:  # - ref * sum over the taps of W / s, per arm: linear in x, so folded in
        per_arm = np.stack([value_cols[a::2].sum(0) for a in (0, 1)]) / REL_SCALE  # (2, H)
        for a in (0, 1):
            wx[4 * past + a] -= per_arm[a]
    else:
        b1 = b1 - value_cols.sum(0) * CENTER / SCALE
    pre = g.op("Gemm", [xf, g.const(wx, "w"), g.const(b1, "b")])
    if net.relative and net.level:
        level = g.normalise(centre)
        if net.level_gate:
            level = g.op("Mul", [level, g.op("Max", [gone, g.gather(gone, [1, 0])])])
        pre = g.op("Add", [pre, g.op("MatMul", [level, g.const(w1[:, 4 * taps:4 * taps + 2].T,
                                                                "w")])])
    if net.jitter_input:
        pre = g.op("Add", [pre, g.op("MatMul", [g.level_features(),
                                                 g.const(w1[:, -2:].T, "w")])])
    delta = g.op("Mul", [g.mlp(pre, net.body[1:]), g.const(SCALE)])
    return _masked_output(g, net, *names, delta)


def _masked_output(g: _Graph, net: MaskedGapNet, centre: str, gone: str, smooth: str, regress: str,
                   n_all: str, n_after: str, delta: str) -> str:
    """:meth:`MaskedGapNet.forward` after the MLP: the bound on seen samples, the linear bridges
    and the two fitted estimates, from the ``(B, 2)`` columns :func:`_masked_gap` reads off; as
    boolean masks and Where, the fewest nodes (each costs a live row about a microsecond). The
    three cases exclude each other: an arm known at every tap has no gap, a bridged gap has a
    known tap, an arm out of view has none."""
    missing = g.op("Greater", [gone, g.const(0.5)])
    if net.seen_bound > 0:  # a seen centre: b * tanh(d / b)
        b = g.const(net.seen_bound)
        if net.bound_level:
            b = g.op("Max", [g.op("Mul", ["level", g.const(net.bound_level)]), b])
        squashed = g.op("Mul", [g.op("Tanh", [g.op("Div", [delta, b])]), b])
        delta = g.op("Where", [missing, delta, squashed])
    y = g.op("Add", [centre, delta])
    if net.linear_bridges:  # a missing centre with a known tap after it: interpolated as it is
        after = net.taps - net.past - 1
        bridged = g.op("And", [missing, g.op("Less", [n_after, g.const(after - 0.5)])])
        y = g.op("Where", [bridged, centre, y])
    if net.smoother and net.smoother_seen:  # a seen centre: the smoother plus the correction
        y = g.op("Where", [missing, y, g.op("Add", [smooth, delta])])
    if net.smoother:  # an arm known at every tap
        y = g.op("Where", [g.op("Less", [n_all, g.const(0.5)]), smooth, y])
    if net.regression:  # no known tap and nothing held (NEUTRAL), the other arm not so
        neutral = g.op("Less", [g.op("Abs", [g.op("Sub", [centre, g.const(NEUTRAL_ANGLE)])]),
                                g.const(1e-6)])
        none = g.op("And", [g.op("Greater", [n_all, g.const(net.taps - 0.5)]), neutral])
        out = g.op("And", [none, g.op("Not", [g.gather(none, [1, 0])])])
        y = g.op("Where", [out, regress, y])
    return y


def _noise_bank(g: _Graph, net: ResidualNoiseNet) -> str:
    """:meth:`ResidualNoiseNet.base` with a bank: one Gemm gives every member of both arms
    (arm-major), blended by each arm's level as in the gap stage's smoother bank."""
    w = net.filter_w.detach().cpu().double().numpy()  # (bank, 9)
    b = net.filter_b.detach().cpu().double().numpy()
    bank = net.bank
    gemm_w = np.zeros((18, 2 * bank))  # flattened x: tap t, arm a at column 2t + a
    for a in (0, 1):
        gemm_w[a::2, a * bank:(a + 1) * bank] = w.T
    members = g.op("Gemm", [g.op("Flatten", ["x"], axis=1), g.const(gemm_w, "w"),
                            g.const(np.tile(b, 2), "b")])
    if bank == 1:
        return members
    return g.blend(members, bank)


def save_onnx(net: nn.Module, path: str | Path, metadata: dict[str, str]) -> Path:
    """Export ``net`` to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(to_onnx(net, metadata), path)
    return path
