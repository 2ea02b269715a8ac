"""Live source: elbow angles from a Luxonis OAK depth camera (depthai v3).

The device graph (:func:`build_camera_pipeline`) produces colour frames and stereo depth aligned to
the colour camera (CAM_A), paired by a ``Sync`` node; :class:`CameraSource` runs it under the same
host-side loop (pose, lifting, angles: ``mocapfilter.replay.graph.GraphSource``) as a recorded
session. The device search is short (``DEPTHAI_SEARCH_TIMEOUT``, default :data:`DEVICE_TIMEOUT_MS`),
so a missing camera is reported in about a second rather than eleven.
"""

from __future__ import annotations

import logging
import os
from datetime import timedelta
from typing import Any

from mocapfilter.replay.graph import (  # first: it turns depthai telemetry off
    DEPTH,
    OAK_DEPTH_SCALE_M,
    RGB,
    CameraError,
    CameraLost,
    FrameTap,
    Graph,
    GraphSource,
    NewestFrames,
)

# isort: split
import depthai as dai
import numpy as np

from mocapfilter.daemon.config import ALIGN_MODES, DEPTH_PRESETS
from mocapfilter.skeleton.lift import Intrinsics

log = logging.getLogger(__name__)

DEVICE_TIMEOUT_MS = 1000


def build_camera_pipeline(pipeline: dai.Pipeline, fps: float, width: int, height: int,
                          depth_preset: str = "DEFAULT", align: str = "auto") -> dai.MessageQueue:
    """The device graph: colour CAM_A, mono CAM_B/CAM_C -> StereoDepth, depth aligned to CAM_A
    (by StereoDepth itself on RVC2, by an ImageAlign node on RVC4), both into a Sync node; returns
    the host queue of synced ``MessageGroup``s ("rgb", "depth").

    Needs a real device (untested without one; type-checked against depthai's stubs).
    """
    if align == "auto":
        rvc4 = pipeline.getDefaultDevice().getPlatform() == dai.Platform.RVC4
        align = "image_align" if rvc4 else "stereo"
    colour = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    rgb_out = colour.requestOutput((width, height), dai.ImgFrame.Type.BGR888i, fps=fps)
    stereo = pipeline.create(dai.node.StereoDepth)
    stereo.setDefaultProfilePreset(getattr(dai.node.StereoDepth.PresetMode, depth_preset))
    left.requestOutput((640, 400), fps=fps).link(stereo.left)
    right.requestOutput((640, 400), fps=fps).link(stereo.right)
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(timedelta(seconds=0.5 / fps))
    rgb_out.link(sync.inputs[RGB])
    if align == "image_align":
        aligner = pipeline.create(dai.node.ImageAlign)
        aligner.setOutputSize(width, height)
        stereo.depth.link(aligner.input)
        rgb_out.link(aligner.inputAlignTo)
        aligner.outputAligned.link(sync.inputs[DEPTH])
    else:
        stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
        stereo.setOutputSize(width, height)
        stereo.depth.link(sync.inputs[DEPTH])
    return sync.out.createOutputQueue(maxSize=4, blocking=False)



def _open_pipeline() -> dai.Pipeline:
    try:
        return dai.Pipeline()
    except RuntimeError as exc:
        raise CameraError(f"no OAK camera found (depthai: {exc}): connect one, or replay a recording"
                          ) from None


class DeviceGraph:
    """The live OAK camera: the device graph started, intrinsics read from its calibration; read
    newest first (:class:`~mocapfilter.replay.graph.NewestFrames`)."""

    name = "oak"

    def __init__(self, fps: float, width: int, height: int, depth_preset: str = "DEFAULT",
                 align: str = "auto") -> None:
        self.pipeline = _open_pipeline()
        try:
            self.frames = NewestFrames(build_camera_pipeline(self.pipeline, fps, width, height,
                                                             depth_preset, align))
            calib = self.pipeline.getDefaultDevice().readCalibration()
            k = calib.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, width, height)
            self.intrinsics = Intrinsics.from_matrix(np.asarray(k))
            self.depth_scale_m = OAK_DEPTH_SCALE_M
            self.pipeline.start()
        except RuntimeError as exc:
            self.close()
            raise CameraError(f"the OAK camera could not be started: {exc}") from None

    @property
    def skipped(self) -> int:
        return self.frames.skipped

    def next_group(self, timeout: timedelta) -> Any:
        if not self.pipeline.isRunning():
            raise CameraLost("the camera pipeline stopped (device disconnected?)")
        try:
            return self.frames.get(timeout)
        except RuntimeError as exc:  # depthai raises on a queue whose device went away
            raise CameraLost(f"the camera stopped sending ({exc})") from None

    def close(self) -> None:
        try:
            self.pipeline.stop()
            self.pipeline.wait()
        except RuntimeError as exc:  # a device already gone cannot be stopped cleanly
            log.debug("closing the camera pipeline: %s", exc)


class CameraSource(GraphSource):
    """The daemon's ``Source`` for a live OAK camera (colour + stereo depth aligned to colour).

    Opening raises :class:`CameraError` (quickly: ``device_timeout_ms``) when no camera is found;
    a camera lost later is reopened with backoff.
    """

    live = True  # the daemon never waits for a slow subscriber

    def __init__(self, fps: float = 30.0, width: int = 640, height: int = 480, threshold: float = 0.5,
                 device_timeout_ms: int = DEVICE_TIMEOUT_MS, model_dir: str | None = None,
                 tap: FrameTap | None = None, depth_preset: str = "DEFAULT", align: str = "auto") -> None:
        if depth_preset not in DEPTH_PRESETS or align not in ALIGN_MODES:
            raise ValueError(f"depth_preset must be one of {DEPTH_PRESETS}, align one of {ALIGN_MODES}")
        self.width, self.height = int(width), int(height)
        self.depth_preset, self.align = depth_preset, align
        self.device_timeout_ms = int(device_timeout_ms)
        super().__init__(self._open_device, "oak", fps, threshold, model_dir, tap)

    def _open_device(self) -> Graph:
        os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", str(self.device_timeout_ms))
        return DeviceGraph(self.source_fps, self.width, self.height, self.depth_preset, self.align)
