"""config.toml: the daemon's settings, loaded strictly.

Every key has a type, a default and (for numbers) a range, declared once in :data:`SCHEMA`. An
unknown section or key, a wrong type or an out-of-range value raises :class:`ConfigError` naming the
file and the key: a typo in a config file must never be silently ignored. Then the keys that must
agree are checked together (:func:`check_together`): endpoints that ZeroMQ can bind, two distinct
ones, CurveZMQ's key files named when it is on.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mocapfilter.skeleton.resample import FPS_RANGE

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


class ConfigError(ValueError):
    """A config file is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Key:
    """One setting: its type, default, allowed range or choices, and what it means."""

    type: type
    default: Any
    doc: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    off: Any = None  # a value outside [low, high] that means "not set" (e.g. 0: from the file)


SOURCE_KINDS = ("replay", "camera")
# depthai's StereoDepth.PresetMode names, and the ways to align depth to colour (kept here, not
# imported from daemon.camera, so that reading a config never loads depthai)
DEPTH_PRESETS = ("DEFAULT", "ACCURACY", "DENSITY", "FAST_ACCURACY", "FAST_DENSITY", "FACE",
                 "HIGH_DETAIL", "ROBOTICS")
ALIGN_MODES = ("auto", "stereo", "image_align")

SCHEMA: dict[str, dict[str, Key]] = {
    "stream": {
        "fps": Key(float, 30.0, "frame rate of the angle stream the cleaner works on", 1.0, 240.0),
    },
    "filter": {
        "model": Key(str, "default", "cleaning model: a shipped name (default, paper) or a folder"),
        "lookahead": Key(int, 16, "frames of future the gap stage waits for", 16, 16),
        "stride": Key(int, 4, "spacing of the paper gap network's input samples", 4, 4),
    },
    "source": {
        "kind": Key(str, "replay", "where frames come from", choices=SOURCE_KINDS),
        "path": Key(str, "", "replay: the recording (angle CSV, AMC, BVH, JSONL capture); "
                             "empty = the bundled sample session"),
        "fast": Key(bool, False, "replay as fast as possible instead of at the recorded rate"),
        "loop": Key(bool, False, "replay: start again at the end"),
        "asf": Key(str, "", "replay of an AMC: its skeleton (empty: the .asf beside it)"),
        "source_fps": Key(float, 0.0, "replay of an AMC: its rate (0: from the CMU index)",
                          FPS_RANGE[0], FPS_RANGE[1], off=0.0),
    },
    "camera": {
        "fps": Key(float, 30.0, "camera frame rate", 1.0, 60.0),
        "width": Key(int, 640, "colour (and aligned depth) width in pixels", 160, 1920),
        "height": Key(int, 480, "colour (and aligned depth) height in pixels", 120, 1080),
        "min_confidence": Key(float, 0.5, "per-arm confidence below which the raw angle is missing",
                              0.0, 1.0),
        "device_timeout_ms": Key(int, 1000, "how long to look for a device", 100, 60000),
        "depth_preset": Key(str, "DEFAULT", "StereoDepth preset", choices=DEPTH_PRESETS),
        "align": Key(str, "auto", "how depth is aligned to colour", choices=ALIGN_MODES),
    },
    "network": {
        "pub": Key(str, "tcp://127.0.0.1:5560", "PUB endpoint (loopback only by default)"),
        "control": Key(str, "tcp://127.0.0.1:5561", "REQ/REP control endpoint"),
        "sndhwm": Key(int, 1000, "messages queued per subscriber: a replay waits for a subscriber "
                                 "this far behind, live drops for it alone", 1, 1_000_000),
        "stall_s": Key(float, 2.0, "replay: seconds a subscriber may take nothing before the "
                                   "replay goes on without it", 0.1, 60.0),
        "heartbeat_s": Key(float, 1.0, "seconds between status messages", 0.05, 60.0),
        "curve": Key(bool, False, "CurveZMQ authentication and encryption on both sockets"),
        "server_secret_key": Key(str, "", "curve: the daemon's secret key file (zmq.auth format)"),
        "authorized_keys": Key(str, "", "curve: folder of the public key files of allowed clients"),
    },
    "daemon": {
        "exit_on_source_end": Key(bool, False, "exit once the source ends (replay) instead of "
                                               "serving the control socket until stopped"),
        "queue_frames": Key(int, 600, "frames buffered between source and pipeline", 1, 100_000),
        "wait_for_subscribers": Key(int, 0, "start the source once this many subscribers have "
                                            "connected (0: at once)", 0, 1000),
        "paused": Key(bool, False, "start the source only at a start control request"),
        "recordings_dir": Key(str, "recordings", "the folder record_start creates its files in "
                                                 "(relative: to the working directory)"),
    },
    "logging": {
        "level": Key(str, "INFO", "standard logging level", choices=LOG_LEVELS),
    },
}


Config = dict[str, dict[str, Any]]


def defaults() -> Config:
    """The settings when no file is given."""
    return {section: {k: key.default for k, key in keys.items()} for section, keys in SCHEMA.items()}


def load_config(path: str | Path | None) -> Config:
    """Read and validate ``path`` over the defaults; ``None`` gives the defaults."""
    config = defaults()
    if path is None:
        return config
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    for section, values in data.items():
        if section not in SCHEMA:
            raise ConfigError(f"{path}: unknown section [{section}]; known: "
                              f"{', '.join(sorted(SCHEMA))}")
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: {section} must be a [section], not a value")
        for name, value in values.items():
            config[section][name] = _check(path, section, name, value)
    check_together(config, str(path))
    return config


_TCP = re.compile(r"tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[^:/\s\[\]]+):(?P<port>\*|[0-9]+)")
_LOCAL = re.compile(r"(ipc|inproc)://\S+")
LOOPBACK_HOSTS = ("localhost", "[::1]")


def check_endpoint(value: str, where: str, bind: bool = True) -> str:
    """``value`` if ZeroMQ can bind it (or, ``bind=False``, connect to it): ``tcp://HOST:PORT``
    with PORT in 1-65535 (or ``*``, any free port, to bind), ``ipc://PATH``, ``inproc://NAME``;
    else a ConfigError naming ``where``."""
    tcp = _TCP.fullmatch(value)
    if tcp is None and _LOCAL.fullmatch(value) is None:
        raise ConfigError(f"{where}: {value!r} is not a ZeroMQ endpoint (expected "
                          "tcp://HOST:PORT, ipc://PATH or inproc://NAME)")
    if tcp is not None:
        port = tcp["port"]
        if port == "*" and not bind:
            raise ConfigError(f"{where}: {value!r}: connect to the daemon's port, not '*'")
        if port != "*" and not 1 <= int(port) <= 65535:
            raise ConfigError(f"{where}: {value!r}: port {port} is not in 1-65535")
    return value


def is_loopback(endpoint: str) -> bool:
    """True for an endpoint only this machine can reach (loopback TCP, ipc, inproc)."""
    tcp = _TCP.fullmatch(endpoint)
    if tcp is None:
        return True
    host = tcp["host"]
    return host in LOOPBACK_HOSTS or host.startswith("127.")


def check_together(config: Config, origin: str) -> None:
    """The keys that must agree; ``origin`` (a file, or the command line) prefixes the error."""
    net, daemon = config["network"], config["daemon"]
    for key in ("pub", "control"):
        check_endpoint(net[key], f"{origin}: [network].{key}")
    if net["pub"] == net["control"] and not net["pub"].endswith(":*"):
        raise ConfigError(f"{origin}: [network].pub and [network].control are both "
                          f"{net['pub']!r}: they must differ")
    if net["curve"]:
        for key, what in (("server_secret_key", "the daemon's .key_secret file"),
                          ("authorized_keys", "the folder of the clients' public .key files")):
            if not net[key]:
                raise ConfigError(f"{origin}: [network].{key} is empty: curve = true needs {what}")
    if daemon["wait_for_subscribers"] and daemon["paused"]:
        raise ConfigError(f"{origin}: [daemon].wait_for_subscribers and [daemon].paused: choose "
                          "one way to start")


def _check(path: Path, section: str, name: str, value: Any) -> Any:
    keys = SCHEMA[section]
    where = f"{path}: [{section}].{name}"
    if name not in keys:
        raise ConfigError(f"{where}: unknown key; known in [{section}]: {', '.join(sorted(keys))}")
    key = keys[name]
    if key.type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, key.type) or isinstance(value, bool) != (key.type is bool):
        raise ConfigError(f"{where}: expected {key.type.__name__}, got {type(value).__name__} "
                          f"{value!r}")
    in_range = key.low is None or key.low <= value <= (key.high if key.high is not None else value)
    if not in_range and value != key.off:  # NaN is in no range
        off = "" if key.off is None else f" (or {key.off!r})"
        raise ConfigError(f"{where}: {value!r} is out of range [{key.low}, {key.high}]{off}")
    if key.choices is not None and value not in key.choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(key.choices)}")
    return value
