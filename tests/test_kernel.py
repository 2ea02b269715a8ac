"""The numpy kernel (models/kernel.py) computes what onnxruntime computes from the same ONNX files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from mocapfilter.models.inference import ModelError, Stage, load_model
from mocapfilter.models.kernel import KERNEL_TOLERANCE, Kernel, KernelError
from mocapfilter.models.windows import masked_windows, paper_gap_inputs
from tests.modelkit import shipped_models


class OrtKernel:
    """The reference: an onnxruntime session (float64, as exported) with the kernel's interface."""

    def __init__(self, path: Path) -> None:
        self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.takes_level = any(i.name == "level" for i in self.session.get_inputs())
        self.inputs = [i.name for i in self.session.get_inputs()]

    def __call__(self, x: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
        feeds = {"x": np.asarray(x, dtype=np.float64)}
        if self.takes_level:
            feeds["level"] = np.asarray(level, dtype=np.float64).reshape(-1, 2)
        return self.session.run(None, feeds)[0]

    def row(self, x, level=None) -> list[float]:
        shape = [1, *self.session.get_inputs()[0].shape[1:]]
        return self(np.asarray(x, dtype=np.float64).reshape(shape), level).ravel().tolist()


def with_onnxruntime(model):
    """The same model with both stages run by onnxruntime."""
    return replace(model, gap=Stage(OrtKernel(model.folder / "gap.onnx")),
                   noise=Stage(OrtKernel(model.folder / "noise.onnx")))


def take(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] / 30.0
    raw = 60 + 40 * np.sin(t * [1.3, 2.1]) + rng.standard_t(3, (n, 2)) * 1.5
    raw[rng.uniform(size=raw.shape) < 0.15] = np.nan
    raw[300:360, 0] = np.nan  # a long gap (bridged, then the networks' guess)
    raw[900:1500, 1] = np.nan  # an arm out of view: the regression on the other
    raw[2000:2300] = np.nan  # both: nothing to estimate
    return raw


def stage_rows(model, raw):
    stream, level, _ = model.prepared(raw)
    rows = model.gap_inputs(stream)
    gap_level = level
    noise_rows = np.random.default_rng(1).uniform(-20, 200, (len(stream), 9, 2))
    if model.kind == "paper":
        noise_rows = noise_rows[:, :, 0]
    return rows, gap_level, noise_rows


def test_the_kernel_cleans_as_onnxruntime_does_on_the_shipped_models():
    """Whole takes through both stages: the float32 kernel against onnxruntime's float64 graphs
    (the largest difference measured: 3e-5 deg, KERNEL_TOLERANCE 1e-3 deg)."""
    raw = take(3000, 0)
    for name, model in shipped_models().items():
        got, want = model.clean(raw), with_onnxruntime(model).clean(raw)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=name)
        np.testing.assert_allclose(got, want, atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)


@pytest.mark.train
def test_every_option_runs_as_in_onnxruntime_in_blocks_and_in_one_row(tmp_path):
    """The test models with every option on (level inputs, smoother banks, bounds, bridges,
    regression, the noise bank): each stage's block and row functions against onnxruntime."""
    pytest.importorskip("torch")
    from tests.modelkit import adaptive_model, bridged_model, random_models

    models = random_models(tmp_path / "random") | {"bridged": bridged_model(tmp_path),
                                                   "adaptive": adaptive_model(tmp_path)}
    raw = take(2500, 3)
    for name, model in models.items():
        rows, level, noise_rows = stage_rows(model, raw)
        for stage, x in (("gap", rows), ("noise", noise_rows)):
            kernel, reference = Kernel(model.folder / f"{stage}.onnx"), OrtKernel(
                model.folder / f"{stage}.onnx")
            lv = level if kernel.takes_level else None
            want = reference(x, lv)
            np.testing.assert_allclose(kernel(x, lv), want, atol=KERNEL_TOLERANCE, rtol=0,
                                       err_msg=f"{name} {stage}")
            for i in range(0, len(x), 97):
                one = x[i].ravel().tolist() if kernel.row_input_is_list else \
                    x[i:i + 1].astype(np.float32)
                got = kernel.row(one, *([level[i].tolist()] if lv is not None else []))
                np.testing.assert_allclose(got, want[i], atol=KERNEL_TOLERANCE, rtol=0,
                                           err_msg=f"{name} {stage} row {i}")
        got, ref = model.clean(raw), with_onnxruntime(model).clean(raw)
        np.testing.assert_allclose(got, ref, atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)


def test_a_file_that_is_not_onnx_names_the_file(tmp_path):
    folder = tmp_path / "broken"
    folder.mkdir()
    (folder / "gap.onnx").write_bytes(b"\xff\xff\xff not a protobuf")
    (folder / "noise.onnx").write_bytes(b"")
    with pytest.raises(ModelError, match=r"broken.gap\.onnx: not a readable ONNX model"):
        load_model(folder)
    with pytest.raises(KernelError, match=r"noise\.onnx: not a readable ONNX model"):
        Kernel(folder / "noise.onnx")


@pytest.mark.train
def test_an_operator_the_kernel_does_not_know_names_the_file_and_the_operator(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Sin", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["b", 2])],
                              [helper.make_tensor_value_info("y", TensorProto.DOUBLE, ["b", 2])])
    onnx.save(helper.make_model(graph), tmp_path / "sin.onnx")
    with pytest.raises(KernelError, match=r"sin\.onnx: the kernel cannot run this Sin node"):
        Kernel(tmp_path / "sin.onnx")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_windows_made_from_one_stream_equal_the_per_row_windows(seed):
    """Batch cleaning takes its gap-stage blocks from one StreamWindows per slice (strided views
    of one copy of the stream plus the corrected entries); every block equals the windows the
    per-row code (the streaming cleaner's) computes for its frames, in float32, bit for bit."""
    raw = take(1500, seed)
    rng = np.random.default_rng(seed)
    for name, model in shipped_models().items():
        windows = model.stream_windows(raw)
        for a, b in [(0, 1500), (0, 37), *sorted(tuple(sorted(rng.integers(0, 1500, 2)))
                                                for _ in range(4))]:
            rows = np.arange(a, b)
            if model.kind == "paper":
                got = windows.paper(a, b)
                want = paper_gap_inputs(raw, rows).astype(np.float32)
            else:
                got = windows.masked(a, b)
                want = masked_windows(raw, model.past, model.lookahead, rows=rows,
                                      dtype=np.float32)
            assert got.dtype == np.float32
            np.testing.assert_array_equal(got, want, err_msg=f"{name} {a}:{b}")


def test_a_row_keeps_its_level_part_for_the_next_row_with_the_same_level_only():
    """The row function keeps the values that depend on the level alone from its last call
    (kernel._row_prologue): rows with the level of the row before, then another level, then the
    first again, each equal bit for bit to the same row through a fresh kernel (nothing kept),
    and within KERNEL_TOLERANCE of its block."""
    model = load_model("default")
    raw = take(600, 4)
    rows, level, noise_rows = stage_rows(model, raw)
    for stage, x in (("gap", rows), ("noise", noise_rows)):
        path = model.folder / f"{stage}.onnx"
        kept = Kernel(path)
        assert "_level_kept" in kept.source  # the shipped nets have a level-only part
        picks = [100, 101, 250, 100, 400, 400, 401]
        levels = [(1.0, 2.0), (1.0, 2.0), (3.5, 0.4), (1.0, 2.0), (float("nan"), 1.0),
                  (float("nan"), 1.0), (0.3, 5.0)]  # (NaN: never equal, so never kept)
        for i, lv in zip(picks, levels, strict=True):
            one = x[i].ravel().tolist() if kept.row_input_is_list else x[i:i + 1].astype(np.float32)
            got = kept.row(one, lv)
            np.testing.assert_array_equal(got, Kernel(path).row(one, lv), err_msg=f"{stage} {i}")
            block = kept(x[i:i + 1], np.array([lv]))
            np.testing.assert_allclose(got, block.ravel(), atol=KERNEL_TOLERANCE, rtol=0)
