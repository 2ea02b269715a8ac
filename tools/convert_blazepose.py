#!/usr/bin/env python3
"""Reproducible conversion of MediaPipe BlazePose (tflite) to ONNX.

Developer-only step. It needs TensorFlow, which the product never needs: run it in a
separate environment built from tools/requirements-convert.txt, e.g.

    python3 -m venv /tmp/convenv
    /tmp/convenv/bin/pip install -r tools/requirements-convert.txt
    /tmp/convenv/bin/python tools/convert_blazepose.py [--wheel PATH]

Steps:
 1. get the wheel mediapipe==0.10.14 (``pip download --no-deps``, or ``--wheel PATH``),
    extract pose_detection.tflite and pose_landmark_full.tflite, record sha256s;
 2. replace the detector's DENSIFY ops (sparse fp16 weights) by dense fp16 constants read
    from tf.lite.Interpreter run with BUILTIN_WITHOUT_DEFAULT_DELEGATES;
 3. convert with tf2onnx at opset 17;
 4. canonical initializer names and node order, so that the files are byte-reproducible;
 5. store the (fp16-exact) weights of the ONNX graph as fp16 initializers followed by a Cast
    to fp32 (lossless: every such value is checked to round-trip exactly), halving the files;
 6. check numerically: tflite interpreter vs onnxruntime on real frames and random inputs,
    and against reference ONNX files if given;
 7. derive pose_landmark_full_seg128.onnx, the landmark model the product runs: the last stage
    of its segmentation head at 128 instead of 256 px (half_resolution_segmentation; alone,
    without TensorFlow: --derive-only);
 8. write models/pose/*.onnx, the licence and MODEL_CARD.md.
"""
from __future__ import annotations

import argparse
import glob
import hashlib
import importlib.metadata as md
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile

import numpy as np

if not hasattr(np, "product"):  # tf2onnx 1.17 calls np.product, removed in NumPy 2
    np.product = np.prod  # type: ignore[attr-defined]

MP_VERSION = "0.10.14"
MEMBERS = {
    "pose_detection": "mediapipe/modules/pose_detection/pose_detection.tflite",
    "pose_landmark_full": "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
}
LICENSE_MEMBER = f"mediapipe-{MP_VERSION}.dist-info/LICENSE"
OPSET = 17
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def get_wheel(wheel: str | None, workdir: str) -> str:
    if wheel:
        return wheel
    subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps",
                    f"mediapipe=={MP_VERSION}", "--only-binary=:all:",
                    "--python-version", "3.11", "--platform", "manylinux2014_x86_64",
                    "-d", workdir], check=True)
    found = glob.glob(os.path.join(workdir, f"mediapipe-{MP_VERSION}-*.whl"))
    if not found:
        raise SystemExit("mediapipe wheel not downloaded")
    return found[0]


# ---------------------------------------------------------------- tflite helpers
def _tf():
    import tensorflow as tf
    return tf


def interpreter(path_or_bytes, reference_kernels=True, preserve=False):
    tf = _tf()
    kw = {}
    if reference_kernels:
        kw["experimental_op_resolver_type"] = \
            tf.lite.experimental.OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES
    if isinstance(path_or_bytes, (bytes, bytearray)):
        kw["model_content"] = bytes(path_or_bytes)
    else:
        kw["model_path"] = path_or_bytes
    it = tf.lite.Interpreter(experimental_preserve_all_tensors=preserve, **kw)
    it.allocate_tensors()
    return it


def run_tflite(it, x: np.ndarray) -> dict[str, np.ndarray]:
    inp = it.get_input_details()[0]
    it.set_tensor(inp["index"], x.astype(np.float32))
    it.invoke()
    return {d["name"]: it.get_tensor(d["index"]).copy() for d in it.get_output_details()}


def densify(src: str, dst: str) -> int:
    """Replace every DENSIFY op by a constant holding its dense (fp16) output."""
    from tensorflow.lite.python import schema_py_generated as schema
    from tensorflow.lite.tools import flatbuffer_utils as fu

    model = fu.read_model(src)
    densify_code = schema.BuiltinOperator.DENSIFY
    codes = [max(oc.builtinCode, oc.deprecatedBuiltinCode) for oc in model.operatorCodes]
    sg = model.subgraphs[0]
    ops = [op for op in sg.operators if codes[op.opcodeIndex] == densify_code]
    if not ops:
        shutil.copyfile(src, dst)
        return 0
    # dense values: reference kernels (XNNPACK would swallow these nodes), all tensors kept
    it = interpreter(src, reference_kernels=True, preserve=True)
    shp = it.get_input_details()[0]["shape"]
    run_tflite(it, np.zeros(shp, np.float32))
    sparse_inputs = set()
    for op in ops:
        out_idx = op.outputs[0]
        t = sg.tensors[out_idx]
        dense = it.get_tensor(out_idx)
        assert dense.dtype == np.float16, dense.dtype  # keep fp16 as stored
        assert list(dense.shape) == list(t.shape), (dense.shape, t.shape)
        buf = schema.BufferT()
        buf.data = np.frombuffer(dense.tobytes(), dtype=np.uint8)
        model.buffers.append(buf)
        t.buffer = len(model.buffers) - 1
        sparse_inputs.add(op.inputs[0])
    sg.operators = [op for op in sg.operators if codes[op.opcodeIndex] != densify_code]
    # the sparse source tensors are now unused: drop their data and sparsity
    for i in sparse_inputs:
        used = any(i in op.inputs for op in sg.operators)
        if not used:
            sg.tensors[i].sparsity = None
            model.buffers[sg.tensors[i].buffer].data = None
    fu.write_model(model, dst)
    return len(ops)


# ------------------------------------------------------------------ onnx helpers
def convert(tflite_path: str, onnx_path: str):
    import tf2onnx
    model_proto, _ = tf2onnx.convert.from_tflite(tflite_path, opset=OPSET)
    return model_proto


def fp16_storage(model):
    """Store fp32 initializers that are exactly fp16 as fp16 + Cast (lossless)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    g = model.graph
    new_inits, casts, n = [], [], 0
    for init in g.initializer:
        if init.data_type == TensorProto.FLOAT:
            a = numpy_helper.to_array(init)
            h = a.astype(np.float16)
            if a.size >= 16 and np.array_equal(h.astype(np.float32), a, equal_nan=True):
                name16 = init.name + "__fp16"
                new_inits.append(numpy_helper.from_array(h, name16))
                casts.append(helper.make_node("Cast", [name16], [init.name],
                                              to=TensorProto.FLOAT,
                                              name=init.name + "__cast"))
                n += 1
                continue
        new_inits.append(init)
    del g.initializer[:]
    g.initializer.extend(new_inits)
    nodes = list(g.node)
    del g.node[:]
    g.node.extend(casts + nodes)
    onnx.checker.check_model(model)
    return model, n


def content_name(init) -> str:
    """An initializer's name after its content (dtype, shape, bytes): ``const_<sha256[:20]>``."""
    from onnx import numpy_helper

    arr = numpy_helper.to_array(init)
    key = hashlib.sha256(f"{init.data_type}|{list(init.dims)}|".encode()
                         + np.ascontiguousarray(arr).tobytes()).hexdigest()[:20]
    return f"const_{key}"


def canonical_names(model):
    """Make the file byte-reproducible: tf2onnx names folded constants in an order that
    varies from run to run, so name every initializer after its content (dtype, shape,
    bytes; identical constants are merged) and sort them."""
    g = model.graph
    rename, keep = {}, {}
    for init in g.initializer:
        new = content_name(init)
        rename[init.name] = new
        if new not in keep:
            init.name = new
            keep[new] = init
    for node in g.node:
        for i, x in enumerate(node.input):
            if x in rename:
                node.input[i] = rename[x]
    del g.initializer[:]
    g.initializer.extend(keep[k] for k in sorted(keep))
    # node order (among parallel branches) varies too: use the post-order of a depth-first
    # walk from the graph outputs, visiting each node's inputs in order
    producer = {o: n for n in g.node for o in n.output if o}
    order, seen = [], set()

    def visit(n):
        stack = [(n, 0)]
        while stack:
            cur, i = stack.pop()
            if i == 0:
                if id(cur) in seen:
                    continue
                seen.add(id(cur))
            ins = [x for x in cur.input if x in producer]
            if i < len(ins):
                stack.append((cur, i + 1))
                nxt = producer[ins[i]]
                if id(nxt) not in seen:
                    stack.append((nxt, 0))
            else:
                order.append(cur)

    for out in g.output:
        if out.name in producer:
            visit(producer[out.name])
    nodes = [type(n)() for n in order]
    for dst, src in zip(nodes, order, strict=True):
        dst.CopyFrom(src)
    del g.node[:]
    g.node.extend(nodes)
    # intermediate values and nodes carry run-dependent "__<counter>" suffixes: drop them and
    # number duplicates in graph order
    import re

    fixed = {v.name for v in list(g.input) + list(g.output)} | set(keep)
    used, vmap = set(fixed), {}

    def uniq(base):
        name, k = base, 1
        while name in used:
            name, k = f"{base}__{k}", k + 1
        used.add(name)
        return name

    for node in g.node:
        for i, x in enumerate(node.output):
            if x and x not in fixed:
                vmap[x] = uniq(re.sub(r"__\d+", "", x))
                node.output[i] = vmap[x]
        for i, x in enumerate(node.input):
            if x in vmap:
                node.input[i] = vmap[x]
    names = set()
    for node in g.node:
        base, name, k = re.sub(r"__\d+", "", node.name), None, 0
        name = base
        while name in names:
            k += 1
            name = f"{base}__{k}"
        names.add(name)
        node.name = name
    del g.value_info[:]
    return model


HALF_SEG = "pose_landmark_full_seg128"  # the landmark model the product runs (see below)
SEG_OUTPUT = "Identity_2"


def half_resolution_segmentation(model):
    """The landmark model with the last stage of its segmentation head at 128 instead of 256 px.

    That stage (a bilinear 2x Resize, two residual depthwise blocks and the 3x3 logit conv, all
    on 8 channels at 256x256) costs a quarter to a third of the whole model on a CPU, for a mask
    that only steers depth sampling. Removing its Resize runs the same layers with the same
    weights on the 128x128 map they would have upsampled; the output becomes a 128x128 logit map
    (the product scales it into the image). Every other output is computed by the same nodes as
    before and comes out bit for bit equal.
    """
    import onnx
    from onnx import numpy_helper

    g = model.graph
    producer = {o: n for n in g.node for o in n.output}
    reshape = producer[SEG_OUTPUT]
    resize, name = None, reshape.input[0]
    while resize is None:  # walk up the head's first inputs to its last Resize
        node = producer[name]
        resize = node if node.op_type == "Resize" else None
        name = node.input[0]
    for node in g.node:
        node.input[:] = [resize.input[0] if x == resize.output[0] else x for x in node.input]
    g.node.remove(resize)
    shape = numpy_helper.from_array(np.array([1, 128, 128, 1], np.int64))
    shape.name = content_name(shape)
    g.initializer.append(shape)
    reshape.input[1] = shape.name
    used = {x for n in g.node for x in n.input}
    inits = sorted((i for i in g.initializer if i.name in used), key=lambda i: i.name)
    del g.initializer[:]
    g.initializer.extend(inits)
    out = next(o for o in g.output if o.name == SEG_OUTPUT)
    out.type.tensor_type.shape.dim[1].dim_value = 128
    out.type.tensor_type.shape.dim[2].dim_value = 128
    onnx.checker.check_model(model)
    return model


def derive_half_seg(full_path: str, out_path: str, inputs: list[tuple[str, np.ndarray]]) -> dict:
    """Write the half-resolution-segmentation model next to the full one and check it: the
    non-segmentation outputs must equal the full model's exactly; the masks are compared by
    IoU at probability 0.5 (the full mask downsampled 2x by area)."""
    import cv2
    import onnx

    onnx.save(half_resolution_segmentation(onnx.load(full_path)), out_path)
    full, half = ort_session(full_path), ort_session(out_path)
    same, ious = 0.0, []
    for name, x in inputs:
        a, b = run_ort(full, x), run_ort(half, x)
        same = max(same, max(float(np.max(np.abs(a[k] - b[k]))) for k in a if k != SEG_OUTPUT))
        if name.startswith("random"):
            continue  # noise has no person to segment
        big = cv2.resize(a[SEG_OUTPUT][0, :, :, 0], (128, 128), interpolation=cv2.INTER_AREA) >= 0
        small = b[SEG_OUTPUT][0, :, :, 0] >= 0
        ious.append(float((big & small).sum() / max(1, (big | small).sum())))
    print(HALF_SEG, "other outputs vs full:", same, "mask IoU:", [round(i, 3) for i in ious])
    return {"sha256": sha256(out_path), "bytes": os.path.getsize(out_path), "same": same,
            "iou_median": float(np.median(ious)), "iou_min": float(np.min(ious)),
            "n": len(inputs), "n_iou": len(ious), "inputs": ", ".join(n for n, _ in inputs)}


def half_seg_section(d: dict) -> str:
    return "\n".join([
        "## The landmark model the product runs: `pose_landmark_full_seg128.onnx`\n",
        "Derived from `pose_landmark_full.onnx` by `half_resolution_segmentation` in "
        "`tools/convert_blazepose.py` (also alone: `--derive-only`, which needs only `onnx` and "
        "`onnxruntime`): the last Resize of the segmentation head (128 -> 256) is removed, so that "
        "head's last stage (two residual depthwise blocks and the logit conv, 8 channels) runs with "
        "the same weights at 128x128 and `Identity_2` becomes [1, 128, 128, 1]. That stage was a "
        "quarter to a third of the model's CPU time (onnxruntime's profile: the 256x256 convolutions, "
        "the Resize and their layout reorders); the mask only steers depth sampling, and the "
        "landmarks do not depend on it.",
        f"- Checked on {d['n']} inputs ({d['inputs']}): every other output equal to the full "
        f"model's (max abs diff {d['same']}); masks (probability >= 0.5) of the {d['n_iou']} "
        "real frames against the full model's downsampled by area: IoU median "
        f"{d['iou_median']:.3f}, min {d['iou_min']:.3f}.",
        f"- `{HALF_SEG}.onnx`: {d['bytes']:,} bytes, sha256 `{d['sha256']}`",
        "- Accuracy on the Bonn excerpt through the product's own pipeline (rotated ROI crops, "
        "lifting): `bench/bench_pose.py --accuracy`, figures in docs/benchmarks.md.\n"])


def write_half_seg_section(card: str, section: str) -> None:
    """Put ``section`` into the card in place of an earlier one (or at its end)."""
    with open(card) as f:
        text = f.read()
    head = section.split("\n", 1)[0]
    if head in text:
        start = text.index(head)
        nxt = text.find("\n## ", start + 1)
        text = text[:start] + section + (text[nxt + 1:] if nxt >= 0 else "")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    with open(card, "w") as f:
        f.write(text)


def ort_session(model_bytes_or_path):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    return ort.InferenceSession(model_bytes_or_path, so, providers=["CPUExecutionProvider"])


def run_ort(sess, x):
    name = sess.get_inputs()[0].name
    outs = sess.run(None, {name: x.astype(np.float32)})
    return {o.name: v for o, v in zip(sess.get_outputs(), outs, strict=True)}


# --------------------------------------------------------------- check inputs
def letterbox(img_rgb: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    import cv2
    h, w = img_rgb.shape[:2]
    s = size / max(h, w)
    m = np.array([[s, 0, (size - s * w) / 2], [0, s, (size - s * h) / 2]], np.float64)
    out = cv2.warpAffine(img_rgb, m, (size, size), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    return out, m


def anchors() -> np.ndarray:
    res = []
    for stride, reps in ((8, 1), (16, 1), (32, 3)):
        n = 224 // stride
        for y in range(n):
            for x in range(n):
                for _ in range(2 * reps):
                    res.append(((x + 0.5) / n, (y + 0.5) / n))
    # layers with the same stride share the grid: order is per layer group, as the model
    return np.array(res, np.float32)


def roi_crop(img_rgb, det_it):
    """Top detection -> rotated ROI crop (256x256, BORDER_REPLICATE), per NOTES.md."""
    import cv2
    lb, m = letterbox(img_rgb, 224)
    out = run_tflite(det_it, (lb.astype(np.float32) / 127.5 - 1.0)[None])
    reg, score = out["Identity"][0], out["Identity_1"][0, :, 0]
    i = int(np.argmax(score))
    a = anchors()[i]
    kp = reg[i, 4:8].reshape(2, 2) / 224.0 + a  # kp0 mid-hip, kp1 (letterbox units)
    kp *= 224.0
    inv = cv2.invertAffineTransform(m)
    kp = kp @ inv[:, :2].T + inv[:, 2]  # frame pixels
    (x0, y0), (x1, y1) = kp
    dx, dy = x1 - x0, y1 - y0
    size = 2.0 * np.hypot(dx, dy) * 1.25
    theta = np.pi / 2 - np.arctan2(-dy, dx)
    c, s = np.cos(theta), np.sin(theta)

    def to_frame(u, v):  # crop units [0,1] -> frame px
        px, py = (u - 0.5) * size, (v - 0.5) * size
        return [x0 + c * px - s * py, y0 + s * px + c * py]

    src = np.float32([to_frame(0, 0), to_frame(1, 0), to_frame(0, 1)])
    dst = np.float32([[0, 0], [256, 0], [0, 256]])
    warp = cv2.getAffineTransform(src, dst)
    crop = cv2.warpAffine(img_rgb, warp, (256, 256), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
    return crop, float(1 / (1 + np.exp(-score[i])))


def check_inputs(frames_glob: str, n_frames: int, n_random: int, det_it):
    import cv2
    files = sorted(glob.glob(frames_glob))
    if files:
        idx = np.linspace(0, len(files) - 1, min(n_frames, len(files))).round().astype(int)
        files = [files[i] for i in idx]
    rng = np.random.default_rng(0)
    det, lmk = [], []
    for f in files:
        img = cv2.cvtColor(cv2.imread(f, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        lb, _ = letterbox(img, 224)
        det.append(("frame " + os.path.basename(f), (lb.astype(np.float32) / 127.5 - 1.0)[None]))
        if det_it is not None:  # None: no TensorFlow here (--derive-only), no detector crops
            crop, p = roi_crop(img, det_it)
            lmk.append((f"roi {os.path.basename(f)} (det p={p:.2f})",
                        (crop.astype(np.float32) / 255.0)[None]))
        lb256, _ = letterbox(img, 256)
        lmk.append(("frame " + os.path.basename(f), (lb256.astype(np.float32) / 255.0)[None]))
    for k in range(n_random):
        det.append((f"random {k}", rng.uniform(-1, 1, (1, 224, 224, 3)).astype(np.float32)))
        lmk.append((f"random {k}", rng.uniform(0, 1, (1, 256, 256, 3)).astype(np.float32)))
    return {"pose_detection": det, "pose_landmark_full": lmk}


def max_abs(a: dict, b: dict) -> dict[str, float]:
    return {k: float(np.max(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64))))
            for k in a}


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in ("tensorflow-cpu", "tf2onnx", "onnx", "onnxruntime", "numpy",
              "opencv-python-headless", "flatbuffers", "protobuf"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = "not installed"
    return out


# ------------------------------------------------------------------------- card
def write_card(path, info):
    v = info["versions"]
    L = []
    a = L.append
    a("# Model card: BlazePose (MediaPipe) pose detector + full landmark model, ONNX\n")
    a("Files: `pose_detection.onnx`, `pose_landmark_full.onnx` (this folder), and "
      f"`{HALF_SEG}.onnx` derived from the latter (last section). Licence: "
      "**Apache-2.0**, copyright Google LLC / The MediaPipe Authors; the licence text shipped "
      f"in the source wheel is `LICENSE-mediapipe-Apache-2.0.txt` (sha256 `{info['license_sha']}`). "
      "The models were converted from TensorFlow Lite to ONNX; weights and architecture are "
      "unchanged, but for the derived file's segmentation head (its section says what changed).\n")
    a("**Users never need TensorFlow or MediaPipe**: the product runs these files with "
      "onnxruntime. TensorFlow is used only by the developer-only script "
      "`tools/convert_blazepose.py`, in a separate environment pinned by "
      "`tools/requirements-convert.txt`.\n")
    a("## Source\n")
    a(f"- PyPI wheel `{os.path.basename(info['wheel'])}` (mediapipe=={MP_VERSION}), "
      f"sha256 `{info['wheel_sha']}`")
    for k, m in MEMBERS.items():
        a(f"- `{m}`: {info['tflite'][k]['bytes']:,} bytes, sha256 `{info['tflite'][k]['sha256']}`")
    a("\n## Conversion (reproduce with `python tools/convert_blazepose.py`)\n")
    a(f"1. `pip download --no-deps mediapipe=={MP_VERSION}`; unzip the two tflite files.")
    a(f"2. Detector only: its {info['densified']['pose_detection']} DENSIFY ops (sparse fp16 "
      "weights) are replaced by dense fp16 constants, read from `tf.lite.Interpreter` with "
      "`BUILTIN_WITHOUT_DEFAULT_DELEGATES` and `experimental_preserve_all_tensors` (XNNPACK gives "
      "wrong values); the densified tflite reproduces the original's outputs bit for bit "
      f"(max abs diff {info['densify_check']}).")
    a(f"3. `tf2onnx.convert.from_tflite(..., opset={OPSET})` (tf2onnx folds the DEQUANTIZE "
      "fp16->fp32 ops into fp32 constants).")
    a("4. Byte-reproducible output: initializers are named after their content, and nodes "
      "are put in a canonical order (depth-first from the outputs) with tf2onnx's run-dependent "
      "`__<counter>` suffixes removed from names. Graph input/output names are unchanged.")
    a("5. Every fp32 initializer whose values are exactly fp16 is stored as fp16 followed by a "
      "`Cast` to fp32 (lossless; onnxruntime folds the casts when it loads the model): "
      + ", ".join(f"{k}: {n} tensors" for k, n in info["fp16_tensors"].items())
      + ". Outputs equal those of the plain fp32 conversion exactly (max abs diff "
      + ", ".join(f"{k}: {d}" for k, d in info["fp16_vs_fp32"].items()) + ").")
    a("\nTool versions: " + ", ".join(f"{k} {x}" for k, x in v.items()) + ".\n")
    a("## Tensors\n")
    a("| model | input | outputs |\n| --- | --- | --- |")
    for k, t in info["tensors"].items():
        a(f"| {k} | " + ", ".join(f"`{n}` {s}" for n, s in t["inputs"]) + " | "
          + ", ".join(f"`{n}` {s}" for n, s in t["outputs"]) + " |")
    a("\n- detector: input RGB scaled to [-1,1], letterboxed (zero border) to 224x224; "
      "`Identity` = box cx, cy, w, h + 4 keypoints (x, y) in 1/224 units relative to the SSD "
      "anchor (strides 8, 16, 32, 32, 32; 2 anchors per location); `Identity_1` = score logits.")
    a("- landmarks: input RGB in [0,1], rotated ROI crop 256x256 (BORDER_REPLICATE); "
      "`Identity` = 39 x (x, y, z, visibility logit, presence logit) in crop pixels; "
      "`Identity_1` pose presence; `Identity_2` segmentation; `Identity_3` heatmaps; "
      "`Identity_4` world landmarks (metres, hip-centred).\n")
    a("## Numeric check\n")
    a("Max abs difference per output over all check inputs: real frames from "
      f"`{info['frames_glob_rel']}` ({info['n_frames']} frames; detector: letterboxed 224; "
      "landmarks: the rotated ROI from the top detection and the letterboxed frame at 256) and "
      f"{info['n_random']} uniform random inputs. `tflite` = tf.lite.Interpreter with reference "
      "kernels (BUILTIN_WITHOUT_DEFAULT_DELEGATES), `tflite-xnnpack` = default interpreter, "
      "`ort` = onnxruntime CPU on the shipped file, `ref-onnx` = a reference conversion of the "
      "same tflite files.\n")
    a("| model | output | max abs value | ort vs tflite | ort vs tflite-xnnpack | ort vs ref-onnx |")
    a("| --- | --- | --- | --- | --- | --- |")
    for k, rows in info["checks"].items():
        for o, d in rows.items():
            a(f"| {k} | `{o}` | {d['scale']:.3g} | {d['tflite']:.3g} | {d['xnnpack']:.3g} | "
              + (f"{d['ref']:.3g}" if d.get("ref") is not None else "n/a") + " |")
    a("\n(`Identity` of the landmark model is in 256-px crop units, so the landmark positions "
      "agree to the stated number of pixels; `Identity_2` is a segmentation logit map whose "
      "values reach about a thousand in magnitude.)")
    a("\n## Output files\n")
    for k, s in info["onnx_sha"].items():
        a(f"- `{k}.onnx`: {info['onnx_bytes'][k]:,} bytes, sha256 `{s}`")
    a("")
    with open(path, "w") as f:
        f.write("\n".join(L))


# ------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--wheel", help="path of mediapipe-0.10.14 wheel (default: pip download)")
    ap.add_argument("--out-dir", default=os.path.join(REPO, "models", "pose"))
    ap.add_argument("--frames", default=os.path.join(
        REPO, "..", "shared", "data", "rgbd", "bonn_crowd", "rgb", "*.png"))
    ap.add_argument("--n-frames", type=int, default=4)
    ap.add_argument("--n-random", type=int, default=3)
    ap.add_argument("--reference-dir", default=os.path.join(REPO, "..", "shared", "models", "pose"),
                    help="folder with reference ONNX conversions to compare against (optional)")
    ap.add_argument("--workdir", help="keep intermediate files here (default: a temp dir)")
    ap.add_argument("--derive-only", action="store_true",
                    help=f"only derive {HALF_SEG}.onnx from the pose_landmark_full.onnx in --out-dir "
                         "and update its section of MODEL_CARD.md (needs onnx and onnxruntime, no "
                         "TensorFlow; checked on letterboxed frames and random inputs)")
    args = ap.parse_args(argv)
    t0 = time.time()
    if args.derive_only:
        lmk = check_inputs(args.frames, args.n_frames, args.n_random, None)["pose_landmark_full"]
        d = derive_half_seg(os.path.join(args.out_dir, "pose_landmark_full.onnx"),
                            os.path.join(args.out_dir, HALF_SEG + ".onnx"), lmk)
        write_half_seg_section(os.path.join(args.out_dir, "MODEL_CARD.md"), half_seg_section(d))
        print(f"done in {time.time() - t0:.1f} s")
        return
    import onnx

    work = args.workdir or tempfile.mkdtemp(prefix="blazepose_")
    os.makedirs(work, exist_ok=True)
    os.makedirs(args.out_dir, exist_ok=True)
    wheel = get_wheel(args.wheel, work)
    info = {"wheel": wheel, "wheel_sha": sha256(wheel), "tflite": {}, "densified": {},
            "fp16_tensors": {}, "fp16_vs_fp32": {}, "tensors": {}, "checks": {},
            "onnx_sha": {}, "onnx_bytes": {}, "versions": versions(),
            "n_random": args.n_random}
    print("wheel", wheel, info["wheel_sha"])
    tfl = {}
    with zipfile.ZipFile(wheel) as z:
        for k, m in MEMBERS.items():
            p = os.path.join(work, k + ".tflite")
            with open(p, "wb") as f:
                f.write(z.read(m))
            tfl[k] = p
            info["tflite"][k] = {"bytes": os.path.getsize(p), "sha256": sha256(p)}
            print(k, info["tflite"][k])
        lic = os.path.join(args.out_dir, "LICENSE-mediapipe-Apache-2.0.txt")
        with open(lic, "wb") as f:
            f.write(z.read(LICENSE_MEMBER))
        info["license_sha"] = sha256(lic)

    det_ref_it = interpreter(tfl["pose_detection"])
    inputs = check_inputs(args.frames, args.n_frames, args.n_random, det_ref_it)
    info["n_frames"] = sum(1 for n, _ in inputs["pose_detection"] if n.startswith("frame"))
    fr = os.path.abspath(args.frames)
    info["frames_glob_rel"] = ("shared/" + fr.split("/shared/", 1)[1]) if "/shared/" in fr else fr

    for k, src in tfl.items():
        dense = os.path.join(work, k + ".dense.tflite")
        info["densified"][k] = densify(src, dense)
        it_ref = interpreter(src)
        it_dense = interpreter(dense)
        it_xnn = interpreter(src, reference_kernels=False)
        d = 0.0
        for _, x in inputs[k]:
            d = max(d, max(max_abs(run_tflite(it_ref, x), run_tflite(it_dense, x)).values()))
        info.setdefault("densify_checks", {})[k] = d
        print(k, "densified ops:", info["densified"][k], "dense vs original tflite:", d)

        m32 = convert(dense, None)
        p32 = os.path.join(work, k + ".fp32.onnx")
        onnx.save(m32, p32)
        m16, n16 = fp16_storage(canonical_names(onnx.load(p32)))
        info["fp16_tensors"][k] = n16
        out = os.path.join(args.out_dir, k + ".onnx")
        onnx.save(m16, out)
        info["onnx_sha"][k] = sha256(out)
        info["onnx_bytes"][k] = os.path.getsize(out)

        s16, s32 = ort_session(out), ort_session(p32)
        ref_path = os.path.join(args.reference_dir, k + ".onnx") if args.reference_dir else None
        sref = ort_session(ref_path) if ref_path and os.path.exists(ref_path) else None
        info["tensors"][k] = {
            "inputs": [(i.name, i.shape) for i in s16.get_inputs()],
            "outputs": [(o.name, o.shape) for o in s16.get_outputs()]}
        rows: dict[str, dict] = {}
        d1632 = 0.0
        for name, x in inputs[k]:
            o16 = run_ort(s16, x)
            d1632 = max(d1632, max(max_abs(o16, run_ort(s32, x)).values()))
            cmp = {"tflite": max_abs(o16, run_tflite(it_ref, x)),
                   "xnnpack": max_abs(o16, run_tflite(it_xnn, x))}
            if sref is not None:
                cmp["ref"] = max_abs(o16, run_ort(sref, x))
            cmp["scale"] = {o: float(np.max(np.abs(v))) for o, v in o16.items()}
            for col, dd in cmp.items():
                for o, v in dd.items():
                    r = rows.setdefault(o, {})
                    r[col] = max(r.get(col, 0.0), v)
            print(f"  {k} {name}: " + json.dumps(
                {c: {o: f"{v:.2e}" for o, v in dd.items()} for c, dd in cmp.items()}))
        info["fp16_vs_fp32"][k] = d1632
        info["checks"][k] = rows
        print(k, "fp16-storage vs fp32 onnx:", d1632, "->", out, info["onnx_sha"][k])

    info["densify_check"] = max(info["densify_checks"].values())
    info["half_seg"] = derive_half_seg(os.path.join(args.out_dir, "pose_landmark_full.onnx"),
                                       os.path.join(args.out_dir, HALF_SEG + ".onnx"),
                                       inputs["pose_landmark_full"])
    card = os.path.join(args.out_dir, "MODEL_CARD.md")
    write_card(card, info)
    write_half_seg_section(card, half_seg_section(info["half_seg"]))
    with open(os.path.join(work, "conversion.json"), "w") as f:
        json.dump(info, f, indent=1, default=str)
    print(json.dumps(info["checks"], indent=1))
    print(f"done in {time.time() - t0:.1f} s; workdir {work}")


if __name__ == "__main__":
    main()
