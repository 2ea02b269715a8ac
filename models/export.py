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

from models.nets import CENTER, REL_SCALE, SCALE, MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet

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

    def gather(self, x: str, index: int | list[int]) -> str:
        """``x[:, index]`` (axis 1); a one-element list keeps the axis."""
        name = self.name("index")
        self.inits.append(numpy_helper.from_array(np.array(index, dtype=np.int64), name))
        return self.op("Gather", [x, name], axis=1)

    def normalise(self, x: str) -> str:
        return self.op("Div", [self.op("Sub", [x, self.const(CENTER)]), self.const(SCALE)])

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
        values, missing = g.name("values"), g.name("missing")
        split = g.name("split")
        g.inits.append(numpy_helper.from_array(np.array([2, 2], dtype=np.int64), split))
        g.nodes.append(helper.make_node("Split", ["x", split], [values, missing], axis=2))
        if net.relative:
            ref = g.gather(values, [net.past])  # (B, 1, 2)
            rel = g.op("Div", [g.op("Sub", [values, ref]), g.const(REL_SCALE)])
            parts = [g.op("Flatten", [rel], axis=1), g.op("Flatten", [missing], axis=1)]
            if net.level:
                level = g.op("Flatten", [g.normalise(ref)], axis=1)
                if net.level_gate:
                    gone = g.op("Flatten", [g.gather(missing, [net.past])], axis=1)  # (B, 2)
                    swapped = g.gather(gone, [1, 0])
                    level = g.op("Mul", [level, g.op("Max", [gone, swapped])])
                parts.append(level)
            hidden = g.mlp(g.op("Concat", parts, axis=1), net.body)
            y = g.op("Add", [g.op("Flatten", [ref], axis=1),
                             g.op("Mul", [hidden, g.const(SCALE)])])
        else:
            features = g.op("Concat", [g.op("Flatten", [g.normalise(values)], axis=1),
                                       g.op("Flatten", [missing], axis=1)], axis=1)
            hidden = g.mlp(features, net.body)
            y = g.op("Add", [g.gather(values, net.past), g.op("Mul", [hidden, g.const(SCALE)])])
        outputs = 2
    elif isinstance(net, ResidualNoiseNet):
        x_info = helper.make_tensor_value_info("x", ONNX_DTYPE, ["batch", 9, 2])
        centre = g.gather("x", 4)
        if net.relative:
            rel = g.op("Div", [g.op("Sub", ["x", g.gather("x", [4])]), g.const(REL_SCALE)])
            hidden = g.mlp(g.op("Flatten", [rel], axis=1), net.body)
        else:
            hidden = g.mlp(g.op("Flatten", [g.normalise("x")], axis=1), net.body)
        y = g.op("Add", [centre, g.op("Mul", [hidden, g.const(SCALE)])])
        outputs = 2
    else:
        raise TypeError(f"no ONNX export for {type(net).__name__}")
    g.nodes.append(helper.make_node("Identity", [y], ["y"]))
    y_info = helper.make_tensor_value_info("y", ONNX_DTYPE, ["batch", outputs])
    graph = helper.make_graph(g.nodes, type(net).__name__, [x_info], [y_info], g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="mocapfilter")
    model.ir_version = 8
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    return model


def save_onnx(net: nn.Module, path: str | Path, metadata: dict[str, str]) -> Path:
    """Export ``net`` to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(to_onnx(net, metadata), path)
    return path
