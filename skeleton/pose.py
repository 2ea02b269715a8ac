"""BlazePose (MediaPipe) person detector + landmark model run with onnxruntime, single person.

The pipeline follows MediaPipe's pose graph, because the models were trained with exactly that
pre/post-processing and deviations (plain resize, zero border on the crop) cost real accuracy:

- detector: 224x224 letterbox (corner-aligned affine, zero border), RGB in [-1, 1], SSD anchors,
  sigmoid score >= 0.5, weighted NMS at IoU 0.3, rotated ROI from detector keypoints 0 (mid-hip)
  and 1 (above the head);
- landmarks: 256x256 crop of that rotated ROI (BORDER_REPLICATE), RGB in [0, 1]; 39 landmarks,
  presence, segmentation; landmarks 33/34 give the next frame's ROI, so the detector only runs
  when tracking is lost.

The product runs the landmark model with its segmentation head's last stage at 128 px
(``pose_landmark_full_seg128.onnx``, derived by tools/convert_blazepose.py: same landmarks bit for
bit, 1.3x faster); either file works here, the mask's size comes from the model's output.

The math (anchors, decoding, NMS, ROI, affine transforms) is kept in pure functions for testing.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

DETECTOR_FILE = "pose_detection.onnx"
LANDMARK_FILE = "pose_landmark_full_seg128.onnx"  # what the product runs
FULL_LANDMARK_FILE = "pose_landmark_full.onnx"  # the plain conversion: the benchmarks' reference
DET_SIZE = 224
LMK_SIZE = 256
NUM_LANDMARKS = 39
SCORE_THRESHOLD = 0.5
NMS_IOU = 0.3
ROI_SCALE = 1.25
PRESENCE_THRESHOLD = 0.5
THREADS = 2  # onnxruntime intra-op threads of the live tracker
MIN_ROI_PX = 16.0  # a smaller tracked ROI cannot hold a person; the detector takes over

REPO_MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "pose"
SHARED_MODEL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "models" / "pose"


def find_model_dir(allow_shared: bool = False) -> Path:
    """Where the pose ONNX files are: the product's own ``models/pose/`` first.

    The reference conversions in ``../shared`` are for development only (tests, benchmarks), so the
    fallback is opt-in; a user's install must never depend on them.
    """
    for directory in (REPO_MODEL_DIR, SHARED_MODEL_DIR if allow_shared else None):
        if directory is not None and all((directory / f).is_file() for f in (DETECTOR_FILE, LANDMARK_FILE)):
            return directory
    raise FileNotFoundError(f"pose models ({DETECTOR_FILE}, {LANDMARK_FILE}) not found in {REPO_MODEL_DIR}")


# ---------------------------------------------------------------------------------------- pure math


def sigmoid(x: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """Logistic function, clipped like MediaPipe (|x| <= 100). In float32 exp(100) overflows to
    inf, which gives the right limit, 0."""
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-np.clip(np.asarray(x, dtype=dtype), -100, 100)))


def ssd_anchors(size: int = DET_SIZE, strides: tuple[int, ...] = (8, 16, 32, 32, 32),
                per_location: int = 2) -> np.ndarray:
    """Anchor centres ``(N, 2)`` in [0, 1], MediaPipe SsdAnchorsCalculator with fixed anchor size.

    Consecutive layers with the same stride share one grid (their anchors are interleaved per cell);
    with a fixed anchor size all anchors of a cell are identical, so only the count per cell matters.
    """
    out = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        cells = math.ceil(size / strides[i])
        centres = (np.arange(cells) + 0.5) / cells
        ys, xs = np.meshgrid(centres, centres, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        out.append(np.repeat(grid, per_location * (j - i), axis=0))
        i = j
    return np.concatenate(out).astype(np.float64)


def decode_detections(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray,
                      size: int = DET_SIZE,
                      threshold: float = SCORE_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``(K, 4)`` as (xmin, ymin, xmax, ymax) plus 4 keypoints ``(K, 4, 2)``, and scores ``(K,)``.

    Outputs are offsets in 1/size units from the anchor centre (anchor size 1). Returned coordinates
    are normalised to the letterboxed input, [0, 1]; only sigmoid(score) >= threshold is kept.
    """
    raw_boxes = np.asarray(raw_boxes, dtype=np.float64).reshape(len(anchors), -1)
    scores = sigmoid(np.asarray(raw_scores).reshape(-1))
    keep = scores >= threshold
    raw, anc, scores = raw_boxes[keep], anchors[keep], scores[keep]
    centre = raw[:, 0:2] / size + anc
    half = raw[:, 2:4] / size / 2
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:12].reshape(-1, 4, 2) / size + anc[:, None, :]
    return np.concatenate([boxes, keypoints.reshape(-1, 8)], axis=1), scores


def iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Intersection over union of one (xmin, ymin, xmax, ymax) box with many."""
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:4], boxes[:, 2:4])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(box[2:4] - box[:2])
    areas = np.prod(boxes[:, 2:4] - boxes[:, :2], axis=1)
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def weighted_nms(dets: np.ndarray, scores: np.ndarray,
                 threshold: float = NMS_IOU) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's weighted NMS: each cluster (IoU > threshold with its best) becomes the score-weighted
    mean of its members, keeping the best score. Averaging steadies keypoints more than hard NMS."""
    order = np.argsort(-scores, kind="stable")
    dets, scores = dets[order], scores[order]
    out, out_scores = [], []
    remaining = np.arange(len(scores))
    while remaining.size:
        best = remaining[0]
        overlap = iou(dets[best], dets[remaining]) > threshold
        overlap[0] = True
        members = remaining[overlap]
        w = scores[members]
        out.append((dets[members] * w[:, None]).sum(axis=0) / w.sum())
        out_scores.append(scores[best])
        remaining = remaining[~overlap]
    if not out:
        return np.zeros((0, dets.shape[1] if dets.ndim == 2 else 12)), np.zeros(0)
    return np.array(out), np.array(out_scores)


@dataclass(frozen=True)
class Roi:
    """Rotated square region in image pixels; rotation (rad) turns the crop's up onto the body axis."""

    cx: float
    cy: float
    size: float
    rotation: float


def normalize_radians(angle: float) -> float:
    """Wrap to [-pi, pi)."""
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


def roi_from_points(centre: np.ndarray, end: np.ndarray, scale: float = ROI_SCALE) -> Roi:
    """ROI from two alignment points (pixels): centre at ``centre``, side 2*|end-centre|*scale,
    rotation 90 deg - atan2(-dy, dx) so that ``end`` points straight up in the crop."""
    dx, dy = float(end[0] - centre[0]), float(end[1] - centre[1])
    rotation = normalize_radians(math.pi / 2 - math.atan2(-dy, dx))
    return Roi(float(centre[0]), float(centre[1]), 2.0 * math.hypot(dx, dy) * scale, rotation)


def roi_corners(roi: Roi) -> np.ndarray:
    """Image positions of the crop's top-left, top-right and bottom-left corners ``(3, 2)``."""
    c, s = math.cos(roi.rotation), math.sin(roi.rotation)
    rot = np.array([[c, -s], [s, c]])
    half = roi.size / 2
    local = np.array([[-half, -half], [half, -half], [-half, half]])
    return local @ rot.T + np.array([roi.cx, roi.cy])


def crop_to_image_matrix(roi: Roi, out_size: int) -> np.ndarray:
    """2x3 affine taking crop pixels (corner-aligned: 0 and out_size are the crop's edges) to image pixels."""
    dst = np.array([[0, 0], [out_size, 0], [0, out_size]], dtype=np.float32)
    return cv2.getAffineTransform(dst, roi_corners(roi).astype(np.float32)).astype(np.float64)


def apply_affine(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 2x3 affine to points ``(..., 2)``."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ matrix[:, :2].T + matrix[:, 2]


def letterbox_roi(width: int, height: int) -> Roi:
    """Whole image, padded to a square around its centre: the detector's keep-aspect-ratio input."""
    return Roi(width / 2, height / 2, float(max(width, height)), 0.0)


def crop(image: np.ndarray, roi: Roi, out_size: int, border: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotated crop of ``image`` into ``out_size``^2 and the crop->image affine used for it."""
    matrix = crop_to_image_matrix(roi, out_size)
    patch = cv2.warpAffine(image, matrix, (out_size, out_size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=border, borderValue=(0, 0, 0))
    return patch, matrix


def refine_with_heatmap(xy_crop: np.ndarray, heatmap: np.ndarray, crop_size: int = LMK_SIZE,
                        kernel: int = 7, min_confidence: float = 0.5) -> np.ndarray:
    """MediaPipe RefineLandmarksFromHeatmap: confidence-weighted mean position in a kernel-sized window
    of the (sigmoid) heatmap, used only where the heatmap is confident; sharpens the regressed points.

    All landmarks at once: each window is gathered as kernel x kernel cells, those outside the
    heatmap weigh 0 (as the clipped windows of MediaPipe's loop leave them out)."""
    hm_h, hm_w, count = heatmap.shape
    out = np.array(xy_crop, dtype=np.float64)
    k = min(count, len(out))
    if k == 0:
        return out
    offset = kernel // 2
    cx = (out[:k, 0] / crop_size * hm_w).astype(np.int64)  # int() truncates towards 0, as astype
    cy = (out[:k, 1] / crop_size * hm_h).astype(np.int64)
    steps = np.arange(-offset, offset + 1)
    xs = cx[:, None, None] + steps[None, None, :]  # (k, 1, kernel)
    ys = cy[:, None, None] + steps[None, :, None]  # (k, kernel, 1)
    inside = (xs >= 0) & (xs < hm_w) & (ys >= 0) & (ys < hm_h)  # (k, kernel, kernel)
    logits = heatmap[np.clip(ys, 0, hm_h - 1), np.clip(xs, 0, hm_w - 1), np.arange(k)[:, None, None]]
    conf = np.where(inside, sigmoid(logits), 0.0)
    total = conf.sum(axis=(1, 2))
    peak = np.where(inside, conf, -np.inf).max(axis=(1, 2))
    use = (peak >= min_confidence) & (total > 0)
    safe = np.where(use, total, 1.0)
    rx = (conf * xs).sum(axis=(1, 2)) / safe / hm_w * crop_size
    ry = (conf * ys).sum(axis=(1, 2)) / safe / hm_h * crop_size
    out[:k, 0] = np.where(use, rx, out[:k, 0])
    out[:k, 1] = np.where(use, ry, out[:k, 1])
    return out


# ------------------------------------------------------------------------------------------ runtime


def onnx_session(path: Path, threads: int) -> Any:
    """An onnxruntime CPU session as the tracker runs its models (the benchmarks' reference too)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    # no busy-waiting between operators: the decode and lift threads need the other core
    # (33 vs 39-49 ms per frame with a decoding thread beside it, equal without)
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


@dataclass
class PoseResult:
    """One person's pose in image pixels. ``detected`` says whether the detector ran for this frame."""

    landmarks: np.ndarray  # (39, 2) image px
    visibility: np.ndarray  # (39,) probabilities
    presence: float
    mask: np.ndarray | None  # (H, W) float32 in [0, 1]
    detected: bool
    roi: Roi | None = None


@dataclass
class PoseTracker:
    """Stateful single-person tracker: detector on the first frame and whenever tracking is lost.

    ``timings`` holds the last frame's per-stage milliseconds (``detector`` is 0 when it did not run).
    """

    model_dir: Path | str | None = None
    threads: int = THREADS
    landmark_file: str = LANDMARK_FILE
    with_mask: bool = True
    refine: bool = True
    timings: dict[str, float] = field(default_factory=dict)
    detector_runs: int = 0

    def __post_init__(self) -> None:
        directory = Path(self.model_dir) if self.model_dir is not None else find_model_dir()
        self._det = onnx_session(directory / DETECTOR_FILE, self.threads)
        self._lmk = onnx_session(directory / self.landmark_file, self.threads)
        self._anchors = ssd_anchors()
        self._roi: Roi | None = None

    def reset(self) -> None:
        """Forget the tracked ROI (e.g. after a scene cut) so the next frame runs the detector."""
        self._roi = None

    def detect(self, bgr: np.ndarray) -> tuple[Roi, float] | None:
        """Best person's ROI in image pixels and its score, or None."""
        h, w = bgr.shape[:2]
        patch, matrix = crop(bgr, letterbox_roi(w, h), DET_SIZE, cv2.BORDER_CONSTANT)
        x = (cv2.cvtColor(patch, cv2.COLOR_BGR2RGB).astype(np.float32) * (2.0 / 255.0) - 1.0)[None]
        raw_boxes, raw_scores = self._det.run(["Identity", "Identity_1"], {"input_1": x})
        dets, scores = decode_detections(raw_boxes, raw_scores, self._anchors)
        if not len(scores):
            return None
        dets, scores = weighted_nms(dets, scores)
        keypoints = apply_affine(matrix, dets[0, 4:12].reshape(4, 2) * DET_SIZE)
        roi = roi_from_points(keypoints[0], keypoints[1])
        return (roi, float(scores[0])) if roi.size >= MIN_ROI_PX else None

    def landmarks(self, bgr: np.ndarray, roi: Roi) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
        """Landmarks (39, 2) image px, visibility (39,), presence, image-space mask for one ROI.

        The crop is cut from the BGR frame and turned to RGB at 256x256, not the whole frame."""
        patch, matrix = crop(bgr, roi, LMK_SIZE, cv2.BORDER_REPLICATE)
        x = (cv2.cvtColor(patch, cv2.COLOR_BGR2RGB).astype(np.float32) * np.float32(1.0 / 255.0))[None]
        names = ["Identity", "Identity_1", "Identity_2"] + (["Identity_3"] if self.refine else [])
        outs = self._lmk.run(names, {"input_1": x})
        raw = outs[0].reshape(NUM_LANDMARKS, 5)
        xy = raw[:, :2].astype(np.float64)
        if self.refine:
            xy = refine_with_heatmap(xy, outs[3][0])
        points = apply_affine(matrix, xy)
        visibility = sigmoid(raw[:, 3])
        presence = float(np.asarray(outs[1]).reshape(-1)[0])
        mask = None
        if self.with_mask:
            h, w = bgr.shape[:2]
            seg = sigmoid(outs[2][0, :, :, 0], np.float32)  # 256 or 128 px: the model says
            mask = cv2.warpAffine(seg, crop_to_image_matrix(roi, seg.shape[0]), (w, h),
                                  flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return points, visibility, presence, mask

    def track(self, bgr_image: np.ndarray) -> PoseResult | None:
        """Pose for one BGR frame, or None when nobody is found.

        Reuses last frame's ROI; when that loses the person (low presence) the detector runs on the
        same frame rather than the next, so a lost track costs one detector call, not a dropped frame.
        """
        t0 = time.perf_counter()
        timings = {"detector": 0.0, "landmark": 0.0}
        detected = False
        result = None
        roi = self._roi
        while True:
            if roi is None:
                if detected:
                    break
                t1 = time.perf_counter()
                found = self.detect(bgr_image)
                timings["detector"] += (time.perf_counter() - t1) * 1000
                self.detector_runs += 1
                detected = True
                roi = found[0] if found else None
                if roi is None:
                    break
            t2 = time.perf_counter()
            points, vis, presence, mask = self.landmarks(bgr_image, roi)
            timings["landmark"] += (time.perf_counter() - t2) * 1000
            if presence >= PRESENCE_THRESHOLD:
                result = PoseResult(points, vis, presence, mask, detected, roi)
                break
            roi = None
        nxt = roi_from_points(result.landmarks[33], result.landmarks[34]) if result else None
        self._roi = nxt if nxt is not None and MIN_ROI_PX <= nxt.size < 1e5 else None  # degenerate: re-detect
        timings["total"] = (time.perf_counter() - t0) * 1000
        self.timings = timings
        return result
