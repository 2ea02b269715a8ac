"""The cleaning networks in plain numpy, read from their ONNX files: one kernel for live and batch.

The exported graphs (``models/training/export.py``) are a few Gemms, tanh and elementwise ops.
Through onnxruntime's Python wrapper one call costs ~19 us even for an Identity graph, which was
most of a live frame; and its float64 Gemm was most of batch cleaning. Here the ONNX file is
decoded with a minimal protobuf reader (the runtime has no ``onnx`` package), its nodes are
translated once into one straight-line numpy function (each node one line, no interpreter), and the
weights are cast to float32, in which the same function serves one live row and a chunk of 16,384
batch rows. Both paths compute in float32 through numpy's matmul, so they agree to float32
rounding (the BLAS may sum a single row in another order than a block of rows), not bit for bit:
``tests/test_kernel.py`` bounds both that difference and the one from onnxruntime's float64
(KERNEL_TOLERANCE).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DTYPE = np.float32  # what the kernel computes in (inputs are cast to it)
# deg: the largest difference the tests allow between the kernel and onnxruntime's float64 on the
# same rows, and between one row alone and in a block (measured on the shipped and the test models:
# docs/benchmarks.md); far below a cleaned angle's own error (~1 deg)
KERNEL_TOLERANCE = 1e-3

_TENSOR_TYPES = {1: np.float32, 6: np.int32, 7: np.int64, 9: np.bool_, 11: np.float64}


class KernelError(ValueError):
    """An ONNX file the kernel cannot read or run; the message names the file and the part."""


@dataclass
class Graph:
    """What the kernel needs of an ONNX model: its nodes in order, weights, inputs, metadata."""

    nodes: list[tuple[str, list[str], list[str], dict]] = field(default_factory=list)
    weights: dict[str, np.ndarray] = field(default_factory=dict)
    inputs: dict[str, tuple[int, ...]] = field(default_factory=dict)  # name: shape of one row
    outputs: list[str] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)


def _fields(data: bytes) -> Iterator[tuple[int, int, int | bytes]]:
    """The protobuf wire format: (field number, wire type, value) of each field of a message."""
    pos, end = 0, len(data)
    while pos < end:
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 2:
            size, pos = _varint(data, pos)
            value, pos = data[pos:pos + size], pos + size
            if pos > end:
                raise ValueError("truncated field")
        elif wire == 1:
            value, pos = struct.unpack_from("<q", data, pos)[0], pos + 8
        elif wire == 5:
            value, pos = struct.unpack_from("<I", data, pos)[0], pos + 4
        else:
            raise ValueError(f"wire type {wire}")
        yield number, wire, value


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7


def _ints(wire: int, value: int | bytes) -> list[int]:
    """A repeated int64 field's items (packed or one per field), two's complement."""
    if wire == 0:
        items = [value]
    else:
        items, pos = [], 0
        while pos < len(value):
            item, pos = _varint(value, pos)
            items.append(item)
    return [i - (1 << 64) if i >= 1 << 63 else i for i in items]


def _tensor(data: bytes) -> tuple[str, np.ndarray]:
    dims: list[int] = []
    name, kind, raw = "", 1, None
    typed: dict[int, bytes] = {}
    for number, wire, value in _fields(data):
        if number == 1:
            dims += _ints(wire, value)
        elif number == 2:
            kind = value
        elif number == 8:
            name = value.decode()
        elif number == 9:
            raw = value
        elif number in (4, 7, 10) and wire == 2:  # packed float_data, int64_data, double_data
            typed[number] = typed.get(number, b"") + value
    if kind not in _TENSOR_TYPES:
        raise ValueError(f"tensor {name!r}: data type {kind}")
    dtype = np.dtype(_TENSOR_TYPES[kind])
    if raw is not None:
        array = np.frombuffer(raw, dtype=dtype.newbyteorder("<"))
    elif typed:
        array = np.frombuffer(next(iter(typed.values())),
                              dtype={4: "<f4", 7: "<i8", 10: "<f8"}[next(iter(typed))]).astype(dtype)
    else:
        array = np.zeros(0, dtype=dtype)
    return name, array.astype(dtype).reshape(dims)


def _attribute(data: bytes) -> tuple[str, object]:
    name, value = "", None
    ints: list[int] = []
    for number, wire, item in _fields(data):
        if number == 1:
            name = item.decode()
        elif number == 2:
            value = struct.unpack("<f", struct.pack("<I", item))[0]
        elif number == 3:
            value = _ints(0, item)[0]
        elif number == 4:
            value = item.decode()
        elif number == 5:
            value = _tensor(item)[1]
        elif number == 8:
            ints += _ints(wire, item)
    return name, ints if ints else value


def read_graph(path: Path) -> Graph:
    """The nodes, weights, input and output names and metadata of the ONNX file ``path``."""
    graph = Graph()
    try:
        for number, _, value in _fields(Path(path).read_bytes()):
            if number == 7:
                _read_graph(value, graph)
            elif number == 14:
                entry = dict((n, v.decode()) for n, _, v in _fields(value))
                graph.metadata[entry.get(1, "")] = entry.get(2, "")
    except (ValueError, IndexError, struct.error, UnicodeDecodeError, TypeError) as error:
        raise KernelError(f"{path}: not a readable ONNX model ({error})") from None
    if not graph.nodes or not graph.outputs:
        raise KernelError(f"{path}: not a readable ONNX model (no graph)")
    return graph


def _read_graph(data: bytes, graph: Graph) -> None:
    for number, _, value in _fields(data):
        if number == 1:
            op, ins, outs, attrs = "", [], [], {}
            for n, _, v in _fields(value):
                if n == 1:
                    ins.append(v.decode())
                elif n == 2:
                    outs.append(v.decode())
                elif n == 4:
                    op = v.decode()
                elif n == 5:
                    key, attr = _attribute(v)
                    attrs[key] = attr
            graph.nodes.append((op, ins, outs, attrs))
        elif number == 5:
            name, array = _tensor(value)
            graph.weights[name] = array
        elif number == 11:
            name, shape = _value_info(value)
            graph.inputs[name] = shape[1:]
        elif number == 12:
            graph.outputs.append(_value_info(value)[0])


def _value_info(data: bytes) -> tuple[str, tuple[int, ...]]:
    """A graph input's or output's name and shape (a named dimension, the batch, reads 1)."""
    name, dims = "", []
    for number, _, value in _fields(data):
        if number == 1:
            name = value.decode()
        elif number == 2:  # TypeProto -> tensor_type -> shape -> dim -> dim_value
            for tensor in (v for n, _, v in _fields(value) if n == 1):
                for shape in (v for n, _, v in _fields(tensor) if n == 2):
                    for dim in (v for n, _, v in _fields(shape) if n == 1):
                        dims.append(next((v for n, _, v in _fields(dim) if n == 1), 1))
    return name, tuple(dims)




SMALL = 24  # values of at most this many numbers per row are plain Python floats in a live row
_BINARY = {"Add": "+", "Sub": "-", "Mul": "*", "Div": "/", "Greater": ">", "Less": "<"}
_UNARY = {"Tanh": "tanh", "Log": "log", "Abs": "abs"}
_ELEMENTWISE = {*_BINARY, *_UNARY, "And", "Not", "Relu", "Max", "Where", "Clip", "Identity"}


def _log(a: float) -> float:
    """``np.log`` on one float: -inf at 0, NaN below (math.log raises)."""
    return math.log(a) if a > 0.0 else (-math.inf if a == 0.0 else math.nan)


def _div(a: float, b: float) -> float:
    """``a / b`` as numpy divides (inf or NaN where b is 0; Python raises)."""
    if b:
        return a / b
    return math.nan if a != a or a == 0.0 else math.copysign(math.inf, a) * math.copysign(1.0, b)


def _flat(index: tuple[int, ...], shape: tuple[int, ...]) -> int:
    return int(np.ravel_multi_index(index, shape)) if shape else 0


class _Translation:
    """The graph's nodes as numpy lines (a block of rows, every value an array with the rows first)
    and as lines for one row (values of at most SMALL numbers as lists of Python floats, bigger
    ones as arrays of one row); shapes are per row, constants' are their own."""

    def __init__(self, graph: Graph, path: Path) -> None:
        self.path = path
        self.names: dict[str, str] = {}
        self.consts = {self.ident(k): v for k, v in graph.weights.items()}
        self.shapes: dict[str, tuple[int, ...]] = {self.ident(k): s for k, s in graph.inputs.items()}
        self.args = [self.ident(k) for k in graph.inputs]
        # values a live row keeps as arrays: matrix products feeding one another through tanh
        producer = {self.ident(o): op for op, _, outs, _ in graph.nodes for o in outs}
        self.arrays: set[str] = set()
        for op, ins, outs, _ in reversed(graph.nodes):
            a = self.ident(ins[0])
            if (op in ("Gemm", "MatMul") and producer.get(a) in ("Tanh", "Gemm", "MatMul")) or (
                    op == "Tanh" and self.ident(outs[0]) in self.arrays):
                self.arrays.add(a)
        self.uses: dict[str, int] = {}
        for _, ins, _, _ in graph.nodes:
            for i in ins:
                self.uses[self.ident(i)] = self.uses.get(self.ident(i), 0) + 1
        self.products: dict[str, tuple[int, list[str]]] = {}  # Mul output: block line, inputs
        self.block: list[str] = []
        self.row: list[str] = []
        # a live row's lines that read nothing but the level input (and constants), and those
        # of their values that the other lines read: the row function keeps them for the last
        # level it saw (a stream's level changes every few frames, its rows come every frame)
        self.level_row: list[str] = []
        level_only = {self.args[1]} if len(self.args) > 1 else set()
        read_by_rest: set[str] = set()
        for op, ins, outs, attrs in graph.nodes:
            ins, outs = [self.ident(i) for i in ins], [self.ident(o) for o in outs]
            try:
                self.block.append(self.block_line(op, ins, outs, attrs))
                line = self.row_line(op, ins, outs, attrs)
            except (ValueError, KeyError, IndexError) as error:
                raise KernelError(f"{path}: the kernel cannot run this {op} node ({error})") from None
            values = [i for i in ins if i and not self.is_const(i)]
            if values and all(i in level_only for i in values):
                level_only.update(outs)
                self.level_row.append(line)
            else:
                read_by_rest.update(values)
                self.row.append(line)
        self.output = self.ident(graph.outputs[0])
        read_by_rest.add(self.output)
        self.level_values = sorted((level_only & read_by_rest) - set(self.args[1:]))

    def ident(self, name: str) -> str:
        return self.names.setdefault(name, f"v{len(self.names)}") if name else ""

    def is_const(self, name: str) -> bool:
        return name in self.consts

    def shape(self, name: str) -> tuple[int, ...]:
        if self.is_const(name):
            c = self.consts[name]
            return c.shape
        return self.shapes[name]

    def small(self, name: str) -> bool:
        """Whether a live row holds ``name`` as a list of Python floats (else an array)."""
        return self.is_const(name) or (int(np.prod(self.shape(name))) <= SMALL
                                       and name not in self.arrays)

    # -- shapes ------------------------------------------------------------------------------
    def infer(self, op: str, ins: list[str], attrs: dict) -> list[tuple[int, ...]]:
        s = [self.shape(i) if i else () for i in ins]
        if op in _ELEMENTWISE:
            operands = [self.shape(i) for i in ins if i and not self.is_const(i)]
            operands += [self.consts[i].shape for i in ins if i and self.is_const(i)]
            return [tuple(np.broadcast_shapes(*operands))]
        if op == "Gemm":
            w = self.consts[ins[1]]
            return [(w.shape[0] if attrs.get("transB", 0) else w.shape[1],)]
        if op == "MatMul":
            return [s[0][:-1] + (self.consts[ins[1]].shape[1],)]
        if op == "Flatten":
            return [(int(np.prod(s[0])),)]
        if op == "Reshape":
            return [tuple(int(d) for d in self.consts[ins[1]])[1:]]
        if op == "Unsqueeze":
            shape = list(s[0])
            for axis in sorted(int(a) for a in self.consts[ins[1]]):
                shape.insert(axis - 1, 1)
            return [tuple(shape)]
        if op == "ReduceSum":
            axes = {int(a) - 1 for a in self.consts[ins[1]]}
            keep = attrs.get("keepdims", 1)
            return [tuple((1 if keep else None) if d in axes else n for d, n in enumerate(s[0])
                          if keep or d not in axes)]
        if op == "Gather":
            index = self.consts[ins[1]]
            return [tuple(index.shape) + s[0][1:]]
        if op == "Split":
            return [(int(n),) + s[0][1:] for n in self.consts[ins[1]]]
        raise ValueError(f"operator {op}")

    def check(self, op: str, ins: list[str], attrs: dict) -> None:
        """Only the forms the exporter writes: batched first inputs, constant weights and
        indices, axis 1 for the row-wise operators."""
        if op in ("Gemm", "MatMul", "Reshape", "Unsqueeze", "ReduceSum", "Gather", "Split") and (
                self.is_const(ins[0]) or not all(self.is_const(i) for i in ins[1:] if i)):
            raise ValueError("its second and later inputs must be constants")
        if op == "Gemm" and (attrs.get("transA", 0) or attrs.get("alpha", 1.0) != 1.0
                             or attrs.get("beta", 1.0) != 1.0):
            raise ValueError("transA, alpha or beta")
        if op in ("Flatten", "Gather", "Split") and attrs.get("axis", 1 if op == "Flatten" else 0) != 1:
            raise ValueError("an axis other than 1")
        if op == "Reshape" and int(self.consts[ins[1]][0]) != -1:
            raise ValueError("a shape whose first dimension is not -1")
        if op == "Unsqueeze" and any(int(a) < 1 for a in self.consts[ins[1]]):
            raise ValueError("axis 0")
        if op == "MatMul" and self.consts[ins[1]].ndim != 2:
            raise ValueError("weights other than a matrix")

    # -- a block of rows ---------------------------------------------------------------------
    def block_line(self, op: str, ins: list[str], outs: list[str], attrs: dict) -> str:
        self.check(op, ins, attrs)
        for o, shape in zip(outs, self.infer(op, ins, attrs), strict=True):
            self.shapes[o] = shape
        if op == "Mul":
            self.products[outs[0]] = (len(self.block), ins)
        a = ins[0]
        if op == "ReduceSum" and a in self.products and self.uses.get(a) == 1 \
                and not attrs.get("keepdims", 1) \
                and [int(x) for x in self.consts[ins[1]]] == [len(self.shape(a))]:
            # a product summed over its last axis, one einsum: ~3x faster than the product and
            # a sum over a short axis (the smoother banks' blend)
            line, (m0, m1) = self.products[a]
            self.block[line] = f"pass  # {a}: in the einsum below"
            return f"{outs[0]} = _np.einsum('...k,...k->...', {m0}, {m1})"
        return self.emit(op, ins, outs, attrs)

    def emit(self, op: str, ins: list[str], outs: list[str], attrs: dict) -> str:
        """The numpy line of a node whose output shapes are known (operands may be expressions)."""
        out, a = outs[0], ins[0]
        if op in _BINARY:
            return f"{out} = {a} {_BINARY[op]} {ins[1]}"
        if op == "Tanh":
            return f"{out} = _tanh_array({a})"
        if op in _UNARY:
            return f"{out} = _np.{_UNARY[op]}({a})"
        if op in ("Identity", "Relu", "Not"):
            return f"{out} = " + {"Identity": a, "Relu": f"_np.maximum({a}, 0)", "Not": f"~{a}"}[op]
        if op == "And":
            return f"{out} = {a} & {ins[1]}"
        if op in ("Where", "Clip"):
            return f"{out} = _np.{op.lower()}({a}, {ins[1]}, {ins[2]})"
        if op == "Max":
            expr = a
            for other in ins[1:]:
                expr = f"_np.maximum({expr}, {other})"
            return f"{out} = {expr}"
        if op in ("Gemm", "MatMul"):
            w = ins[1]
            if attrs.get("transB", 0):
                self.consts[w] = np.ascontiguousarray(self.consts[w].T)  # (in, out), once
                attrs["transB"] = 0  # the row line reads the same, transposed weights
            bias = f" + {ins[2]}" if len(ins) > 2 and ins[2] else ""
            return f"{out} = {a} @ {w}" + (f"; {out} += {ins[2]}" if bias else "")  # in place
        if op in ("Flatten", "Reshape"):
            return f"{out} = {a}.reshape((-1,) + {self.shapes[out]})"
        if op == "Unsqueeze":
            return f"{out} = _np.expand_dims({a}, {tuple(int(x) for x in self.consts[ins[1]])})"
        if op == "ReduceSum":
            axes = tuple(int(x) for x in self.consts[ins[1]])
            return f"{out} = {a}.sum(axis={axes}, keepdims={bool(attrs.get('keepdims', 1))})"
        if op == "Gather":
            return f"{out} = {a}[:, {self._index(ins[1])}]"
        starts = np.concatenate([[0], np.cumsum(self.consts[ins[1]])])  # Split
        return "; ".join(f"{o} = {a}[:, {int(p)}:{int(q)}]"
                         for o, p, q in zip(outs, starts[:-1], starts[1:], strict=True))

    def _index(self, name: str) -> str:
        index = self.consts[name]
        if index.ndim == 0:
            return str(int(index))
        items = [int(i) for i in index]
        if items == list(range(items[0], items[0] + len(items))):  # a slice: a view, no copy
            return f"{items[0]}:{items[0] + len(items)}"
        return str(items)

    # -- one row -----------------------------------------------------------------------------
    def element(self, name: str, shape: tuple[int, ...], index: tuple[int, ...]) -> str:
        """The expression of ``name`` at ``index`` of the broadcast ``shape`` (one row)."""
        own = self.shape(name)
        if self.is_const(name):
            c = self.consts[name]
            while c.ndim > len(shape):
                c = c[0]
            value = c[tuple(0 if n == 1 else i for n, i in zip(c.shape, index[len(index) - c.ndim:],
                                                               strict=True))]
            return repr(bool(value)) if c.dtype == np.bool_ else repr(float(value))
        at = tuple(0 if n == 1 else i for n, i in zip(own, index[len(index) - len(own):],
                                                       strict=True))
        return f"{name}[{_flat(at, own)}]"

    def as_array(self, name: str) -> str:
        """``name`` as an array of one row, whatever its form in the row function."""
        if self.is_const(name) or not self.small(name):
            return name
        return f"_np.array({name}, dtype=_f).reshape((1,) + {self.shape(name)})"

    def row_line(self, op: str, ins: list[str], outs: list[str], attrs: dict) -> str:
        out, a = outs[0], ins[0]
        shape = self.shapes[out]
        small_out = all(self.small(o) for o in outs)
        every = [i for i in ins if i]
        if op in _ELEMENTWISE and small_out and all(self.small(i) for i in every):
            items = [self._scalar(op, ins, shape, index) for index in np.ndindex(*shape)]
            return f"{out} = [{', '.join(items)}]"
        if op in ("Flatten", "Reshape", "Unsqueeze", "Identity") and self.small(a) and small_out:
            return f"{out} = {a}"  # a list is flat already
        if op == "ReduceSum" and self.small(a):
            own = self.shape(a)
            axes = {int(x) - 1 for x in self.consts[ins[1]]}
            sums: dict[tuple[int, ...], list[str]] = {}
            for index in np.ndindex(*own):
                key = tuple(0 if d in axes else i for d, i in enumerate(index))
                sums.setdefault(key, []).append(f"{a}[{_flat(index, own)}]")
            return f"{out} = [{', '.join('(' + ' + '.join(t) + ')' for t in sums.values())}]"
        if op in ("Gather", "Split") and small_out:
            own = self.shape(a)
            source = a if self.small(a) else f"_t_{out}"
            pre = "" if self.small(a) else f"{source} = {a}.ravel().tolist(); "
            inner = int(np.prod(own[1:]))
            if op == "Gather":
                index = self.consts[ins[1]]
                picks = [int(index)] if index.ndim == 0 else [int(i) for i in index]
                items = [f"{source}[{p * inner + j}]" for p in picks for j in range(inner)]
                return f"{pre}{out} = [{', '.join(items)}]"
            starts = np.concatenate([[0], np.cumsum(self.consts[ins[1]])]) * inner
            return pre + "; ".join(f"{o} = {source}[{int(p)}:{int(q)}]"
                                   for o, p, q in zip(outs, starts[:-1], starts[1:], strict=True))
        # numpy on one-row arrays, small inputs made arrays, small outputs made lists
        line = self.emit(op, [self.as_array(i) if i else i for i in ins], outs, attrs)
        lists = "; ".join(f"{o} = {o}.ravel().tolist()" for o in outs if self.small(o))
        return line + (f"; {lists}" if lists else "")

    def _scalar(self, op: str, ins: list[str], shape: tuple[int, ...], index: tuple[int, ...]) -> str:
        e = [self.element(i, shape, index) for i in ins if i]
        if op in _BINARY:
            if op == "Div" and not self.is_const(ins[1]):
                return f"_div({e[0]}, {e[1]})"
            return f"({e[0]} {_BINARY[op]} {e[1]})"
        if op in _UNARY:
            return f"_{_UNARY[op]}({e[0]})"
        if op == "Identity":
            return e[0]
        # Relu, Clip and Max as expressions (the elements are names or numbers, cheap to read
        # twice): a call per element would cost more than the comparison
        if op == "Relu":
            return f"({e[0]} if {e[0]} > 0.0 else 0.0)"
        if op == "Not":
            return f"(not {e[0]})"
        if op == "And":
            return f"({e[0]} and {e[1]})"
        if op == "Where":
            return f"({e[1]} if {e[0]} else {e[2]})"
        if op == "Clip":
            return f"({e[1]} if {e[0]} < {e[1]} else {e[2]} if {e[0]} > {e[2]} else {e[0]})"
        if len(e) == 2:  # Max
            return f"({e[0]} if {e[0]} >= {e[1]} or {e[0]} != {e[0]} else {e[1]})"
        expr = e[0]
        for other in e[1:]:
            expr = f"_max({expr}, {other})"
        return expr


def _max(a: float, b: float) -> float:
    return a if a >= b or a != a else b


def _merged_gemms(graph: Graph) -> Graph:
    """Gemms of one input (the masked gap net's first layer and its read-offs) as one Gemm and a
    Split: one matrix product instead of two (a live row's costliest calls)."""
    by_input: dict[str, list[int]] = {}
    for k, (op, ins, _, attrs) in enumerate(graph.nodes):
        if op == "Gemm" and len(ins) == 3 and ins[1] in graph.weights and ins[2] in graph.weights \
                and set(attrs) <= {"transB"}:
            by_input.setdefault(ins[0], []).append(k)
    drop: set[int] = set()
    for group in (g for g in by_input.values() if len(g) > 1):
        ws, bs, outs = [], [], []
        for k in group:
            _, (_, w, b), (out,), attrs = graph.nodes[k]
            weight = graph.weights[w]
            ws.append(weight.T if attrs.get("transB", 0) else weight)
            bs.append(np.broadcast_to(graph.weights[b], (ws[-1].shape[1],)))
            outs.append(out)
        first = group[0]
        a = graph.nodes[first][1][0]
        name = f"merged_{first}"
        graph.weights |= {f"{name}_w": np.concatenate(ws, axis=1),
                          f"{name}_b": np.concatenate(bs),
                          f"{name}_split": np.array([w.shape[1] for w in ws], dtype=np.int64)}
        graph.nodes[first] = ("Gemm", [a, f"{name}_w", f"{name}_b"], [name], {})
        graph.nodes.insert(first + 1, ("Split", [name, f"{name}_split"], outs, {"axis": 1}))
        drop |= {k + 1 for k in group[1:]}  # indices after the insertion
        break  # one group per pass (indices shift); the exporter writes at most one
    graph.nodes = [n for k, n in enumerate(graph.nodes) if k not in drop]
    return graph


def _graph_index(graph: Graph) -> tuple[dict[str, int], dict[str, int]]:
    """How many nodes read each value, and which node makes it (the folds' "no other use")."""
    uses: dict[str, int] = {}
    for _, ins, _, _ in graph.nodes:
        for i in ins:
            uses[i] = uses.get(i, 0) + 1
    made = {o: k for k, (_, _, outs, _) in enumerate(graph.nodes) for o in outs}
    return uses, made


def _folded_centring(graph: Graph) -> Graph:
    """``Flatten((x - x[:, t]) / d)`` into a Gemm (a window's taps relative to its centre tap t,
    scaled: the default noise net's input) folded into the Gemm's weights, which then reads
    ``Flatten(x)`` itself (the Flatten of x already in the graph when there is one, so that
    _merged_gemms merges the two products): four numpy calls fewer, the broadcast subtraction
    the costliest of them. Only for a graph input x and intermediates with no other use."""
    uses, made = _graph_index(graph)
    w = graph.weights
    flat_of = {ins[0]: outs[0] for op, ins, outs, attrs in graph.nodes
               if op == "Flatten" and attrs.get("axis", 1) == 1}

    def single(name: str, op: str) -> tuple[int, list[str], dict] | None:
        k = made.get(name)
        if k is None or graph.nodes[k][0] != op or uses.get(name, 0) != 1:
            return None
        return k, graph.nodes[k][1], graph.nodes[k][3]

    for k, (op, ins, outs, attrs) in enumerate(graph.nodes):
        if op != "Gemm" or len(ins) != 3 or set(attrs) - {"transB"} or ins[1] not in w:
            continue
        flat = single(ins[0], "Flatten")
        div = flat and flat[2].get("axis", 1) == 1 and single(flat[1][0], "Div")
        scale = div and w.get(div[1][1])
        sub = scale is not None and getattr(scale, "size", 0) == 1 and single(div[1][0], "Sub")
        gather = sub and single(sub[1][1], "Gather")
        if not gather or gather[1][0] != sub[1][0] or gather[2].get("axis", 0) != 1 \
                or sub[1][0] not in graph.inputs or gather[1][1] not in w \
                or w[gather[1][1]].size != 1 or len(graph.inputs[sub[1][0]]) != 2:
            continue
        x, (taps, channels) = sub[1][0], graph.inputs[sub[1][0]]
        centre = int(w[gather[1][1]].reshape(-1)[0])
        weight = (w[ins[1]].T if attrs.get("transB", 0) else w[ins[1]]) / float(scale.reshape(-1)[0])
        weight = weight.reshape(taps, channels, -1).copy()
        weight[centre] -= weight.sum(axis=0)  # - x[t] times every tap's weight, per channel
        w[f"centred_{k}_w"] = weight.reshape(taps * channels, -1)
        if x in flat_of:  # read the Flatten of x there is; this one goes
            drop = {flat[0]}
            source = flat_of[x]
        else:  # this Flatten reads x itself
            graph.nodes[flat[0]] = ("Flatten", [x], [ins[0]], {"axis": 1})
            drop, source = set(), ins[0]
        graph.nodes[k] = ("Gemm", [source, f"centred_{k}_w", ins[2]], outs, {})
        drop |= {div[0], sub[0], gather[0]}
        graph.nodes = [n for j, n in enumerate(graph.nodes) if j not in drop]
        return _folded_centring(graph)  # indices shifted: look again
    return graph


def _folded_affine(graph: Graph) -> Graph:
    """Constant shifts and scales next to a Gemm folded into its weights: ``(x - c) / d`` before
    it (the paper nets' normalisation) and ``* c + d`` after it (their output scale): two numpy
    calls fewer on each side, which a live row pays per call. Only where the intermediate values
    have no other use."""
    uses, made = _graph_index(graph)
    w = graph.weights

    def scalar(name: str) -> float | None:
        value = w.get(name)
        return float(value.reshape(-1)[0]) if value is not None and value.size == 1 else None

    def node(name: str, op: str) -> tuple[int, list[str]] | None:
        k = made.get(name)
        if k is None or graph.nodes[k][0] != op or uses.get(name, 0) != 1:
            return None
        return k, graph.nodes[k][1]

    drop: set[int] = set()
    for k, (op, ins, outs, attrs) in enumerate(graph.nodes):
        if op != "Gemm" or len(ins) != 3 or set(attrs) - {"transB"} or ins[1] not in w \
                or ins[2] not in w:
            continue
        weight = w[ins[1]].T if attrs.get("transB", 0) else w[ins[1]]  # (in, out)
        bias = np.broadcast_to(w[ins[2]], (weight.shape[1],)).astype(weight.dtype)
        div = node(ins[0], "Div")
        sub = node(div[1][0], "Sub") if div else None
        if div and sub and scalar(div[1][1]) and scalar(sub[1][1]) is not None:
            c, d = scalar(sub[1][1]), scalar(div[1][1])
            bias = bias - (c / d) * weight.sum(axis=0)
            weight = weight / d
            ins = [sub[1][0], *ins[1:]]
            drop |= {div[0], sub[0]}
        consumers = [j for j, n in enumerate(graph.nodes) if outs[0] in n[1]]
        mul = graph.nodes[consumers[0]] if len(consumers) == 1 else None
        if mul and mul[0] == "Mul" and uses.get(outs[0]) == 1 and scalar(mul[1][1]) is not None:
            add_k = [j for j, n in enumerate(graph.nodes) if mul[2][0] in n[1]]
            add = graph.nodes[add_k[0]] if len(add_k) == 1 else None
            scale = scalar(mul[1][1])
            weight, bias = weight * scale, bias * scale
            out = mul[2][0]
            drop.add(consumers[0])
            if add and add[0] == "Add" and uses.get(out) == 1 and scalar(add[1][1]) is not None:
                bias = bias + scalar(add[1][1])
                out = add[2][0]
                drop.add(add_k[0])
            outs = [out]
        w[f"folded_{k}_w"], w[f"folded_{k}_b"] = weight, bias
        graph.nodes[k] = ("Gemm", [ins[0], f"folded_{k}_w", f"folded_{k}_b"], outs, {})
    graph.nodes = [n for j, n in enumerate(graph.nodes) if j not in drop]
    return graph


_FEW = 1024  # values: below this many, np.tanh (one numpy call) is faster than _tanh_array's five


def _tanh_array(x: np.ndarray) -> np.ndarray:
    """``tanh`` of an array as 2 / (1 + exp(-2x)) - 1 in one buffer: numpy's float32 exp is
    vectorised, its tanh less so (measured here: 1.9 vs 2.6 ns per value, most of the paper nets'
    time). Within 2e-7 of tanh (float32 rounding of the 1 it is near), exact at +-inf; a small
    array (a live row) takes np.tanh, whose single call costs less."""
    if x.size < _FEW:
        return np.tanh(x)
    e = np.multiply(x, x.dtype.type(-2.0))
    np.exp(e, out=e)
    e += 1.0
    np.divide(2.0, e, out=e)
    e -= 1.0
    return e


_ROW_SCOPE = {"_tanh": math.tanh, "_tanh_array": _tanh_array, "_log": _log, "_abs": abs,
              "_div": _div, "_max": _max}


def _row_prologue(t: _Translation) -> list[str]:
    """The row function's first lines: the values that depend on the level alone, kept from the
    last call when the level is the same (equal floats: the same values), else computed."""
    if not t.level_row:
        return []
    level, kept = t.args[1], ", ".join(t.level_values) + ("," if len(t.level_values) == 1 else "")
    return [f"_key = tuple({level}); _last = _level_kept[0]",
            "if _last[0] == _key:",
            f"    {kept} = _last[1]" if t.level_values else "    pass",
            "else:",
            *(f"    {line}" for line in t.level_row),
            f"    _level_kept[0] = (_key, ({kept}))"]


class Kernel:
    """One network of an ONNX file as two numpy functions translated from its graph: ``block``
    for many rows (float32 arrays), ``row`` for one live row (its small values as Python floats;
    the same operations)."""

    def __init__(self, path: Path) -> None:
        graph = _merged_gemms(_folded_affine(_folded_centring(read_graph(path))))
        self.path, self.metadata = Path(path), graph.metadata
        self.inputs = dict(graph.inputs)
        if next(iter(self.inputs), None) != "x" or set(self.inputs) - {"x", "level"}:
            raise KernelError(f"{path}: expected the inputs x and optionally level "
                              f"(got {', '.join(self.inputs) or 'none'})")
        t = _Translation(graph, Path(path))
        consts = {k: (v.astype(DTYPE) if v.dtype == np.float64 else v) for k, v in t.consts.items()}
        scope: dict[str, object] = {"_np": np, "_f": DTYPE, **_ROW_SCOPE, **consts}
        args = ", ".join(t.args)
        self.source = (f"def block({args}):\n    " + "\n    ".join(t.block)
                       + f"\n    return {t.output}\n\n"
                       + f"def row({args}):\n    " + "\n    ".join(_row_prologue(t) + t.row)
                       + f"\n    return {t.output}\n")
        scope["_level_kept"] = [(None, ())]  # (the level, its values): one item, swapped whole
        exec(compile(self.source, f"<kernel {path}>", "exec"), scope)  # noqa: S102 - our translation
        self.block: Callable[..., np.ndarray] = scope["block"]  # type: ignore[assignment]
        self.row: Callable[..., list[float]] = scope["row"]  # type: ignore[assignment]
        self.row_input_is_list = t.small(t.args[0])

    @property
    def takes_level(self) -> bool:
        return "level" in self.inputs

    def __call__(self, x: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
        """The network's output for the rows ``x`` (and their levels ``(rows, 2)``)."""
        x = np.asarray(x, dtype=DTYPE)
        if self.takes_level:
            return self.block(x, np.asarray(level, dtype=DTYPE).reshape(-1, 2))
        return self.block(x)
