"""The ``mocapfilter`` command line."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocapfilter.daemon.config import ConfigError, load_config
from mocapfilter.daemon.plugins.base import PluginError
from mocapfilter.models.inference import ModelError
from mocapfilter.skeleton.anglestream import AngleStream, format_angle_csv
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.sources import KINDS, native_stream, to_rate

log = logging.getLogger("mocapfilter")

SAMPLE = Path(__file__).resolve().parents[1] / "skeleton" / "data" / "sample_walk.bvh"


def _summary(stream: AngleStream, source: str) -> str:
    """A short table for the terminal: what came in, what is missing, the range of motion."""
    lines = [f"{source}: {len(stream)} frames at {stream.fps:g} fps "
             f"({len(stream) / stream.fps if stream.fps else 0:.1f} s)",
             f"{'elbow':<6} {'missing':>8} {'min':>7} {'max':>7} {'mean':>7}  (degrees)"]
    for side in ("left", "right"):
        values = getattr(stream, side)
        ok = values[~np.isnan(values)]
        stats = (f"{ok.min():7.1f} {ok.max():7.1f} {ok.mean():7.1f}" if len(ok)
                 else f"{'-':>7} {'-':>7} {'-':>7}")
        lines.append(f"{side:<6} {len(values) - len(ok):>8} {stats}")
    return "\n".join(lines)


def cmd_angles(args: argparse.Namespace, config: dict) -> int:
    source = Path(args.input) if args.input else SAMPLE
    stream = native_stream(source, asf=args.asf, fps=args.fps, kind=args.kind)
    if not args.source_rate:
        stream = to_rate(stream, config["stream"]["fps"])
    text = format_angle_csv(stream)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
        print(f"wrote {args.output}", file=sys.stderr)
    print(_summary(stream, source.name), file=sys.stderr)
    return 0


def cmd_clean(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.models.cleanfile import clean_file
    from mocapfilter.models.inference import load_model

    model = load_model(args.model)
    cleaned = clean_file(model, args.input, args.output, asf=args.asf, fps=args.fps, kind=args.kind)
    print(f"wrote {args.output} (model {model.name})", file=sys.stderr)
    print(_summary(cleaned, f"{Path(args.input).name} cleaned"), file=sys.stderr)
    return 0


# Intel MKL (torch's CPU BLAS) may pick code paths by memory alignment and thread count, so the
# same seed gave other weights in 3 of 9 `mocapfilter train` runs (first-layer weights off by up
# to 2.6e-3 from the first epoch); with these, 8 of 8 came out byte-identical
# (docs/model_experiments.md). Read when MKL loads, so set before torch is imported.
MKL_REPRODUCIBLE = {"MKL_CBWR": "AUTO,STRICT", "MKL_DYNAMIC": "FALSE"}


def _from_train_extra(module: str, name: str, command: str):
    """``module.name``, or None (said on stderr) when the training extra (torch) is missing."""
    for key, value in MKL_REPRODUCIBLE.items():
        os.environ.setdefault(key, value)
    try:
        return getattr(importlib.import_module(module), name)
    except ImportError as exc:
        print(f"mocapfilter {command} needs the training extra (pip install -e '.[train]'): {exc}",
              file=sys.stderr)
        return None


def cmd_train(args: argparse.Namespace, config: dict) -> int:
    train_and_save = _from_train_extra("mocapfilter.models.training.trainrun", "train_and_save", "train")
    if train_and_save is None:
        return 1
    names = ("paper", "default") if args.model == "all" else (args.model,)
    for name in names:
        folder = train_and_save(name, args.data, Path(args.output) / name, seed=args.seed,
                                quick=args.quick, command=" ".join(["mocapfilter", *sys.argv[1:]]))
        print(f"wrote {folder}", file=sys.stderr)
    return 0


def cmd_eval(args: argparse.Namespace, config: dict) -> int:
    run_eval = _from_train_extra("mocapfilter.models.training.evalrun", "run_eval", "eval")
    if run_eval is None:
        return 1
    print(run_eval(args.data, Path(args.work), Path(args.out), tuple(args.seeds), args.subjects,
                   kinect=args.kinect, update_cards=args.update_cards, quick=args.quick))
    return 0


def cmd_run(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.runner import build_daemon, serve

    serve(build_daemon(config))
    return 0


def cmd_replay(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.runner import build_daemon, serve

    config["source"].update(kind="replay", path=args.recording or "", fast=args.fast,
                            loop=args.loop, asf=args.asf or "", source_fps=args.fps or 0.0)
    config["daemon"]["exit_on_source_end"] = not args.keep_running
    serve(build_daemon(config))
    return 0


def cmd_record(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.camera import CameraError, CameraSource
    from mocapfilter.replay.recorder import SessionRecorder, record

    cam = config["camera"]
    output = args.output or time.strftime("session-%Y%m%d-%H%M%S.mcap")
    recorder = SessionRecorder(output, cam["fps"])
    source = CameraSource(fps=cam["fps"], width=cam["width"], height=cam["height"],
                          threshold=cam["min_confidence"], device_timeout_ms=cam["device_timeout_ms"],
                          tap=recorder, depth_preset=cam["depth_preset"], align=cam["align"])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        record(source, recorder, stop, args.seconds, report=lambda line: print(line, file=sys.stderr))
    except CameraError as exc:
        print(f"mocapfilter record: {exc}", file=sys.stderr)
        return 1
    finally:
        recorder.close()
    unreadable = f" ({recorder.skipped} unreadable frames not recorded)" if recorder.skipped else ""
    print(f"wrote {output}: {recorder.frames} frames{unreadable}", file=sys.stderr)
    return 0


def cmd_import_rgbd(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.replay.rgbd_import import import_rgbd
    from mocapfilter.skeleton.lift import Intrinsics

    fx, fy, cx, cy = args.intrinsics
    frames = import_rgbd(args.folder, args.output, Intrinsics(fx, fy, cx, cy),
                         depth_units_per_m=args.depth_units_per_m, fps=args.fps,
                         lossless_colour=args.lossless_colour)
    print(f"wrote {args.output}: {frames} frames", file=sys.stderr)
    return 0


def cmd_keys(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.security import create_keys

    for name in args.names:
        public, secret = create_keys(args.folder, name)
        print(f"{name}: public {public}, secret {secret}")
    return 0


def cmd_listen(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.client import Subscriber, load_curve_keys
    from mocapfilter.daemon.listener import build_plugins, daemon_info, listen, topics_of

    plugins = build_plugins(args.plugin or [["print"]])
    curve = (load_curve_keys(args.server_key, args.client_key)
             if args.server_key and args.client_key else None)
    with Subscriber(args.endpoint or config["network"]["pub"], topics_of(plugins, args.until_end),
                    curve=curve) as sub:
        info = daemon_info(args.control or config["network"]["control"])
        listen(sub, plugins, info, until_end=args.until_end, seconds=args.seconds)
        if sub.lost:
            print(f"lost {sub.lost} cleaned frames (this subscriber was too slow)", file=sys.stderr)
    return 0


def cmd_demo(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.listener import demo

    return demo(Path(args.plot), fast=args.fast, model=config["filter"]["model"])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mocapfilter",
        description="Elbow angles from motion capture, cleaned by small neural networks.")
    parser.add_argument("--config", metavar="FILE", help="config.toml to use (default: built-in)")
    parser.add_argument("--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="override [logging].level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    angles = sub.add_parser(
        "angles", help="elbow angles of an AMC, BVH or Kinect file as an angle-stream CSV",
        description="Write both elbow flexion angles (degrees, 0 = straight arm) of a motion file "
                    "as the project's angle-stream CSV (frame,time,left,right). Without INPUT, "
                    "uses the bundled sample walk.")
    angles.add_argument("input", nargs="?", help="AMC, BVH, Kinect v2 CSV or angle-stream CSV")
    angles.add_argument("-o", "--output", default="-", help="output CSV (default: stdout)")
    angles.add_argument("--asf", help="skeleton of an AMC file (default: the one .asf beside it)")
    angles.add_argument("--fps", type=float, help="source frame rate (AMC has none; default: the "
                        "CMU index.csv if found)")
    angles.add_argument("--kind", choices=KINDS, help="input format (default: from the file)")
    angles.add_argument("--source-rate", action="store_true",
                        help="keep the source frame rate instead of resampling to [stream].fps")
    angles.set_defaults(func=cmd_angles)

    clean = sub.add_parser(
        "clean", help="clean the elbows of an angle-stream CSV, AMC or BVH file",
        description="Fill gaps and remove jitter from both elbow angles. Writes the same format: an "
                    "angle-stream CSV at 30 fps, or a copy of the AMC/BVH where only the elbow "
                    "channels changed.")
    clean.add_argument("input", help="angle-stream CSV, Kinect v2 CSV, AMC or BVH")
    clean.add_argument("-o", "--output", required=True, help="output file (same format as input)")
    clean.add_argument("--model", default="default",
                       help="shipped model name (default, paper) or a model folder")
    clean.add_argument("--asf", help="skeleton of an AMC file (default: the one .asf beside it)")
    clean.add_argument("--fps", type=float, help="source frame rate (AMC has none)")
    clean.add_argument("--kind", choices=KINDS, help="input format (default: from the file)")
    clean.set_defaults(func=cmd_clean)

    train = sub.add_parser(
        "train", help="train the cleaning models from CMU ASF/AMC data (needs the train extra)",
        description="Reproduce the shipped models: same data and seed give the same model files.")
    train.add_argument("--data", required=True, help="CMU folder (07/07.asf, 07/07_01.amc, ...)")
    train.add_argument("--model", choices=("paper", "default", "offline", "all"), default="all",
                       help="all = paper and default; offline (the whole-take model) trains alone")
    train.add_argument("-o", "--output", required=True, help="folder to write MODEL/ into")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--quick", action="store_true", help="a tiny run (tests, smoke checks)")
    train.set_defaults(func=cmd_train)

    ev = sub.add_parser(
        "eval", help="the accuracy benchmark (leave-one-subject-out; needs the train extra)",
        description="Train both networks without each subject in turn, corrupt that subject's takes "
                    "with the five protocols and score every method on the same inputs.")
    ev.add_argument("--data", required=True, help="CMU folder")
    ev.add_argument("--work", default=".mocapfilter-eval", help="cache of the per-fold models")
    ev.add_argument("--out", default="docs", help="where accuracy.md, accuracy.json and plots go")
    ev.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ev.add_argument("--subjects", nargs="+", help="only these subject folders")
    ev.add_argument("--kinect", help="folder of real Kinect v2 CSVs to clean as well")
    ev.add_argument("--update-cards", action="store_true",
                    help="write the held-out metrics into the shipped models' cards")
    ev.add_argument("--quick", action="store_true", help="tiny training (smoke test)")
    ev.set_defaults(func=cmd_eval)

    run = sub.add_parser(
        "run", help="start the daemon with the source named in config.toml",
        description="Publish raw and cleaned elbow angles over ZeroMQ (see docs/protocol.md) until "
                    "SIGINT/SIGTERM; every frame already received is cleaned and published first.")
    run.set_defaults(func=cmd_run)

    rp = sub.add_parser(
        "replay", help="run the daemon on a recording (CSV, AMC, BVH, JSONL capture, session)",
        description="Run the daemon on a recording, paced at its real rate (or --fast), and exit "
                    "when it ends. Without RECORDING, the bundled sample session.")
    rp.add_argument("recording", nargs="?",
                    help="angle-stream CSV, AMC, BVH, JSONL capture, or an RGB-D session (.mcap: "
                         "pose and lifting run as on the live camera)")
    rp.add_argument("--fast", action="store_true", help="as fast as possible")
    rp.add_argument("--loop", action="store_true", help="start again at the end")
    rp.add_argument("--asf", help="skeleton of an AMC recording")
    rp.add_argument("--fps", type=float, help="rate of an AMC recording")
    rp.add_argument("--keep-running", action="store_true",
                    help="keep serving the control socket after the recording ends")
    rp.set_defaults(func=cmd_replay)

    ls = sub.add_parser(
        "listen", help="run subscriber plugins on a running daemon's stream",
        description="Subscribe to the daemon and feed every message to plugins. Built-in plugins: "
                    "print, jsonl, csv, amc, bvh, osc, plot (see docs/plugins.md); installed "
                    "packages add more through the mocapfilter.plugins entry points.")
    ls.add_argument("--plugin", action="append", nargs="+", metavar=("NAME", "KEY=VALUE"),
                    help="a plugin and its options, e.g. --plugin csv path=take.csv (repeatable; "
                         "default: print)")
    ls.add_argument("--endpoint", help="PUB endpoint (default: [network].pub)")
    ls.add_argument("--control", help="control endpoint, for the daemon's info")
    ls.add_argument("--until-end", action="store_true", help="exit when the source ends")
    ls.add_argument("--seconds", type=float, help="exit after this long")
    ls.add_argument("--server-key", help="curve: the daemon's public key file")
    ls.add_argument("--client-key", help="curve: this client's secret key file")
    ls.set_defaults(func=cmd_listen)

    dm = sub.add_parser(
        "demo", help="replay the bundled sample session through the daemon to a subscriber",
        description="The embedded default: no camera and no data needed. Starts the daemon on "
                    "loopback, replays the bundled 20-s sample session (a walk from the project's "
                    "gait model, corrupted by the simulator), prints the cleaned stream live and "
                    "writes a plot of raw vs cleaned at the end.")
    dm.add_argument("--plot", default="mocapfilter_demo.png", help="PNG to write at the end")
    dm.add_argument("--fast", action="store_true", help="replay as fast as possible")
    dm.set_defaults(func=cmd_demo)

    rec = sub.add_parser(
        "record", help="record the live OAK camera to a session (.mcap)",
        description="Record colour, lossless 16-bit depth, intrinsics, timestamps and the raw elbow "
                    "angles of the live camera ([camera] in config.toml) until Ctrl-C or --seconds. "
                    "Each frame is flushed as it is written: a kill loses at most the last one. "
                    "Replay it with: mocapfilter replay SESSION.mcap")
    rec.add_argument("-o", "--output", help="session file (default: session-DATE-TIME.mcap)")
    rec.add_argument("--seconds", type=float, help="stop after this long")
    rec.set_defaults(func=cmd_record)

    imp = sub.add_parser(
        "import-rgbd", help="convert a TUM/Bonn folder of colour + 16-bit depth PNGs to a session",
        description="Read FOLDER/associations.txt (or rgb.txt + depth.txt, paired by nearest "
                    "timestamp), the colour and depth PNGs it lists, and write a session that "
                    "`mocapfilter replay` runs through the live camera's pose and lifting path.")
    imp.add_argument("folder", help="folder with rgb/, depth/ and associations.txt")
    imp.add_argument("-o", "--output", required=True, help="session file to write (.mcap)")
    imp.add_argument("--intrinsics", type=float, nargs=4, required=True,
                     metavar=("FX", "FY", "CX", "CY"), help="colour camera intrinsics (pixels)")
    imp.add_argument("--depth-units-per-m", type=float, default=5000.0,
                     help="depth PNG value per metre (TUM and Bonn: 5000, the default)")
    imp.add_argument("--fps", type=float, help="nominal rate (default: from the timestamps)")
    imp.add_argument("--lossless-colour", action="store_true",
                     help="keep the colour files' own bytes (PNG) instead of JPEG q95: exact, but "
                          "2.5x larger and ~4x slower to replay")
    imp.set_defaults(func=cmd_import_rgbd)

    keys = sub.add_parser("keys", help="create CurveZMQ key pairs for [network].curve",
                          description="Write NAME.key (public) and NAME.key_secret files.")
    keys.add_argument("folder")
    keys.add_argument("names", nargs="+", help="e.g. server client")
    keys.set_defaults(func=cmd_keys)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level or config["logging"]["level"],
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args, config)
    except MocapFormatError as exc:
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 1
    except (OSError, ModelError, ConfigError, PluginError) as exc:
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
