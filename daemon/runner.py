"""Wiring for the command line: a source from the config, the daemon, signal handling."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from pathlib import Path

from mocapfilter.daemon.service import Daemon, Source
from mocapfilter.models.inference import load_model

log = logging.getLogger(__name__)


def is_session(path: str) -> bool:
    """A recorded RGB-D session (replay/session.py) rather than an angle recording."""
    return Path(path).suffix.lower() == ".mcap"


def source_factory(config: dict) -> Callable[[], Source]:
    """A function that opens the configured source (called in the source thread)."""
    src = config["source"]
    if src["kind"] == "camera":
        cam = config["camera"]

        def open_camera() -> Source:
            from mocapfilter.daemon.camera import CameraSource  # depthai is only imported when used

            return CameraSource(fps=cam["fps"], width=cam["width"], height=cam["height"],
                                threshold=cam["min_confidence"],
                                device_timeout_ms=cam["device_timeout_ms"],
                                depth_preset=cam["depth_preset"], align=cam["align"])
        return open_camera

    def open_replay() -> Source:
        from mocapfilter.replay.source import ReplaySource

        if is_session(src["path"]):  # colour + depth: pose and lifting, as from the live camera
            from mocapfilter.replay.session_source import session_source

            return session_source(src["path"], fast=src["fast"], loop=src["loop"],
                                  threshold=config["camera"]["min_confidence"])
        return ReplaySource(src["path"] or None, fast=src["fast"], loop=src["loop"],
                            asf=src["asf"] or None, fps=src["source_fps"] or None)
    return open_replay


def build_daemon(config: dict, context=None) -> Daemon:
    return Daemon(config, load_model(config["filter"]["model"]), source_factory(config), context)


def serve(daemon: Daemon) -> None:
    """Run ``daemon`` in this thread until SIGINT/SIGTERM (or its source ends, if configured)."""
    def stop(signum, _frame) -> None:
        log.info("signal %s: finishing the frames already received", signal.Signals(signum).name)
        daemon.request_stop()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
    log.info("publishing on %s, control on %s", daemon.pub_endpoint, daemon.control_endpoint)
    daemon.run()
