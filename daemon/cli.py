"""The ``mocapfilter`` command line."""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

import numpy as np

from mocapfilter.daemon.config import SCHEMA, ConfigError, check_endpoint, load_config
from mocapfilter.daemon.plugins.base import PluginError
from mocapfilter.models.inference import ModelError
from mocapfilter.skeleton.angles import SIDES
from mocapfilter.skeleton.anglestream import AngleStream, format_angle_csv
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import check_fps
from mocapfilter.skeleton.sources import KINDS, native_stream, to_rate

log = logging.getLogger("mocapfilter")

SAMPLE = Path(__file__).resolve().parents[1] / "skeleton" / "data" / "sample_walk.bvh"
ARMS_METAVAR = "L_UPPER,L_FORE,L_HAND:R_UPPER,R_FORE,R_HAND"
ARMS_HELP = ("a BVH's arm joints (shoulder, elbow, wrist per side), where their names are not "
             "among the known ones")


def _stats(values: np.ndarray) -> str:
    ok = values[np.isfinite(values)]
    return (f"{ok.min():7.1f} {ok.max():7.1f} {ok.mean():7.1f}" if len(ok)
            else f"{'-':>7} {'-':>7} {'-':>7}")


def _summary(stream: AngleStream, source: str, rejected: dict[str, int]) -> str:
    """A short table for the terminal: what came in, what is missing (samples outside the plausible
    range included, and counted apart), the range of motion."""
    lines = [f"{source}: {len(stream)} frames at {stream.fps:g} fps "
             f"({len(stream) / stream.fps if stream.fps else 0:.1f} s)",
             f"{'elbow':<6} {'missing':>8} {'rejected':>8} {'min':>7} {'max':>7} {'mean':>7}  "
             "(degrees; rejected: outside the plausible range, now missing)"]
    for side in SIDES:
        values = getattr(stream, side)
        lines.append(f"{side:<6} {int(np.isnan(values).sum()):>8} {rejected[side]:>8} "
                     f"{_stats(values)}")
    return "\n".join(lines)


def _clean_summary(report) -> str:
    """What ``clean`` did to one file, per arm: samples missing in the input (rejected ones
    included), rejected as implausible, filled by the cleaner, still missing in the output, and
    seen samples the cleaner replaced as outliers (flagged filled in a CSV)."""
    stream = report.cleaned
    lines = [f"{report.source.name} -> {report.output} (model {report.model}): {len(stream)} "
             f"frames at {stream.fps:g} fps ({len(stream) / stream.fps if stream.fps else 0:.1f} s)",
             f"{'elbow':<6} {'missing':>8} {'rejected':>8} {'filled':>8} {'unfilled':>8} "
             f"{'replaced':>8} {'min':>7} {'max':>7} {'mean':>7}  (degrees, after cleaning)"]
    for side in SIDES:
        lines.append(f"{side:<6} {report.missing[side]:>8} {report.rejected[side]:>8} "
                     f"{report.filled[side]:>8} {report.still_missing[side]:>8} "
                     f"{report.replaced[side]:>8} {_stats(getattr(stream, side))}")
    return "\n".join(lines)


def _arms(text: str | None) -> dict[str, tuple[str, str, str] | None] | None:
    """``--arms L_UPPER,L_FORE,L_HAND:R_UPPER,R_FORE,R_HAND`` (a side left empty: no arm)."""
    if text is None:
        return None
    sides = text.split(":")
    arms: dict[str, tuple[str, str, str] | None] = {}
    for side, names in zip(SIDES, sides, strict=False):
        joints = tuple(n.strip() for n in names.split(",")) if names.strip() else None
        if len(sides) != 2 or (joints is not None and (len(joints) != 3 or not all(joints))):
            raise argparse.ArgumentTypeError(
                f"expected LEFT_UPPER,LEFT_FORE,LEFT_HAND:RIGHT_UPPER,RIGHT_FORE,RIGHT_HAND (three "
                f"joint names per side, one side may be empty), got {text!r}")
        arms[side] = joints  # type: ignore[assignment]
    return arms


def cmd_angles(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.skeleton.angles import drop_implausible

    source = Path(args.input) if args.input else SAMPLE
    stream = native_stream(source, asf=args.asf, fps=args.fps, kind=args.kind, arms=args.arms)
    rejected = {}
    for side in SIDES:
        values, rejected[side] = drop_implausible(getattr(stream, side))
        setattr(stream, side, values)
    if not args.source_rate:
        stream = to_rate(stream, config["stream"]["fps"])
    text = format_angle_csv(stream)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
        print(f"wrote {args.output}", file=sys.stderr)
    print(_summary(stream, source.name, rejected), file=sys.stderr)
    return 0


CLEAN_SUFFIXES = (".csv", ".txt", ".amc", ".bvh")  # what a folder given to `clean` is read for


def _clean_jobs(inputs: list[str], output: str) -> list[tuple[Path, Path]] | None:
    """(input, output) pairs of a batch (several inputs, a folder, or an output folder), or None
    for one file into one file. Refuses a batch that would write a file twice or over its input."""
    paths = [Path(p) for p in inputs]
    folder = Path(output)
    batch = (len(paths) > 1 or any(p.is_dir() for p in paths) or folder.is_dir()
             or output.endswith(("/", os.sep)))
    if not batch:
        return None
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(f for f in path.iterdir() if f.is_file()
                           and f.suffix.lower() in CLEAN_SUFFIXES)
            if not found:
                raise MocapFormatError(path, None, "no .csv, .amc or .bvh file in this folder")
            files += found
        else:
            files.append(path)
    jobs = [(f, folder / f.name) for f in files]
    seen: dict[Path, Path] = {}
    for src, dst in jobs:
        if dst in seen:
            raise MocapFormatError(dst, None, f"{seen[dst]} and {src} would both be written here")
        if dst.resolve() == src.resolve():
            raise MocapFormatError(dst, None, "the output would overwrite its input: give another "
                                   "folder with -o")
        seen[dst] = src
    return jobs


def _pair(counts: dict[str, int]) -> str:
    return f"{counts['left']}/{counts['right']}"


def _batch_table(rows: list[tuple[Path, object]]) -> str:
    """One line per file of a batch: what was cleaned, filled and left missing, or the error."""
    lines = [f"{'file':<28} {'frames':>8} {'fps':>6} {'filled L/R':>13} {'unfilled L/R':>13} "
             f"{'rejected L/R':>13} {'replaced L/R':>13}  result"]
    for src, result in rows:
        name = src.name if len(src.name) <= 28 else src.name[:25] + "..."
        if isinstance(result, Exception):
            lines.append(f"{name:<28} {'-':>8} {'-':>6} {'-':>13} {'-':>13} {'-':>13} {'-':>13}  "
                         f"FAILED: {result}")
            continue
        report = result
        lines.append(f"{name:<28} {len(report.cleaned):>8} {report.cleaned.fps:>6g} "
                     f"{_pair(report.filled):>13} {_pair(report.still_missing):>13} "
                     f"{_pair(report.rejected):>13} {_pair(report.replaced):>13}  "
                     f"wrote {report.output}")
    return "\n".join(lines)


def cmd_clean(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.models.cleanfile import CLEAN_MODEL, clean_file
    from mocapfilter.models.inference import kept_heap, load_model

    kept_heap()  # this process only cleans: numpy's temporaries keep their pages (glibc)
    jobs = _clean_jobs(args.input, args.output)
    model = load_model(config["filter"]["model"] if args.live else args.model or CLEAN_MODEL)
    options = dict(asf=args.asf, fps=args.fps, kind=args.kind, arms=args.arms)
    if jobs is None:
        report = clean_file(model, args.input[0], args.output, **options)
        print(_clean_summary(report), file=sys.stderr)
        return 0
    from tqdm import tqdm

    Path(args.output).mkdir(parents=True, exist_ok=True)
    rows: list[tuple[Path, object]] = []
    # one bar on a terminal; nothing when stderr is a file or a pipe (disable=None)
    for src, dst in tqdm(jobs, desc=f"clean (model {model.name})", unit="file", disable=None,
                         file=sys.stderr):
        try:
            rows.append((src, clean_file(model, src, dst, **options)))
        except (MocapFormatError, OSError) as exc:
            rows.append((src, exc))
    print(_batch_table(rows), file=sys.stderr)
    failed = sum(isinstance(r, Exception) for _, r in rows)
    if failed:
        print(f"mocapfilter clean: {failed} of {len(rows)} files failed (the others were "
              "written)", file=sys.stderr)
    return 1 if failed else 0


# The same data and seed give the same model files on any x86-64 CPU only if every kernel runs
# the same code path with the same split of the work (docs/model_experiments.md, "Reproducible
# training"): Intel MKL (torch's BLAS and LAPACK) on its SSE2 path, the one it keeps on every
# Intel or AMD CPU, in its strict reproducible mode; torch's own kernels (ATen: tanh, sums,
# optimiser steps) without the AVX2/AVX-512 variants it picks per CPU; one thread. Read when
# torch loads, so set before it is imported; a value already in the environment wins.
TRAIN_ENV = {"MKL_CBWR": "COMPATIBLE,STRICT", "MKL_DYNAMIC": "FALSE", "ATEN_CPU_CAPABILITY": "default"}
TRAIN_THREADS = 1  # torch (OpenMP and MKL) threads of train and eval, whatever OMP_NUM_THREADS says


def pin_training() -> None:
    """Set TRAIN_ENV (where the environment has no value) and import torch with TRAIN_THREADS
    threads; ImportError when torch is missing."""
    for key, value in TRAIN_ENV.items():
        os.environ.setdefault(key, value)
    importlib.import_module("torch").set_num_threads(TRAIN_THREADS)


def _from_train_extra(module: str, name: str, command: str):
    """``module.name``, or None (said on stderr) when the training extra (torch) is missing."""
    try:
        pin_training()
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
    if args.rgbd and not args.intrinsics:
        print("mocapfilter eval: --rgbd needs --intrinsics FX FY CX CY (the colour camera's)",
              file=sys.stderr)
        return 1
    print(run_eval(args.data, Path(args.work), Path(args.out), tuple(args.seeds), args.subjects,
                   kinect=args.kinect, update_cards=args.update_cards, quick=args.quick,
                   rgbd=args.rgbd, intrinsics=tuple(args.intrinsics) if args.intrinsics else None))
    return 0


def _daemon_flags(args: argparse.Namespace, config: dict) -> None:
    """--pub/--control over the config, then the keys that must agree checked together."""
    from mocapfilter.daemon.config import check_together

    for key in ("pub", "control"):
        if getattr(args, key):
            config["network"][key] = getattr(args, key)
    check_together(config, "--config and the command line")


def _serve_and_report(config: dict, command: str) -> int:
    """Run the daemon until it stops; non-zero (the reason in one line) when its source failed."""
    from mocapfilter.daemon.runner import build_daemon, serve

    daemon = build_daemon(config)
    serve(daemon)
    if daemon.failure is not None:
        print(f"mocapfilter {command}: the source failed: {daemon.failure}", file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace, config: dict) -> int:
    _daemon_flags(args, config)
    return _serve_and_report(config, "run")


def cmd_replay(args: argparse.Namespace, config: dict) -> int:
    config["source"].update(kind="replay", path=args.recording or "", fast=args.fast,
                            loop=args.loop, asf=args.asf or "", source_fps=args.fps or 0.0)
    config["daemon"]["exit_on_source_end"] = not args.keep_running
    if args.wait_for_subscribers is not None:
        config["daemon"]["wait_for_subscribers"] = args.wait_for_subscribers
    if args.paused:
        config["daemon"]["paused"] = True
    _daemon_flags(args, config)
    return _serve_and_report(config, "replay")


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


def cmd_view(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.view import SessionView, serve_view
    from mocapfilter.models.inference import load_model

    view = SessionView(args.session, load_model(config["filter"]["model"]), host=args.host,
                       port=args.port, fps=config["stream"]["fps"],
                       threshold=config["camera"]["min_confidence"])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    report = serve_view(view, stop, args.fast, say=lambda line: print(line, file=sys.stderr))
    print(f"showed {report.frames} frames of {args.session} (a person in {report.posed}), "
          f"{report.cleaned} cleaned", file=sys.stderr)
    return 0


def cmd_keys(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.security import create_keys

    for name in args.names:
        public, secret = create_keys(args.folder, name, force=args.force)
        print(f"{name}: public {public}, secret {secret} (readable by you only)")
    return 0


def cmd_listen(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.client import Subscriber, load_curve_keys
    from mocapfilter.daemon.config import check_endpoint
    from mocapfilter.daemon.listener import build_plugins, daemon_info, listen, topics_of

    if bool(args.server_key) != bool(args.client_key):
        print("mocapfilter listen: CurveZMQ needs both --server-key (the daemon's public key file) "
              "and --client-key (this client's .key_secret file)", file=sys.stderr)
        return 2
    pub = check_endpoint(args.pub or config["network"]["pub"], "--pub / [network].pub", bind=False)
    control = check_endpoint(args.control or config["network"]["control"],
                             "--control / [network].control", bind=False)
    plugins = build_plugins(args.plugin or [["print"]])
    curve = load_curve_keys(args.server_key, args.client_key) if args.server_key else None
    topics = topics_of(plugins, args.until_end)
    def say(line: str) -> None:
        print(f"mocapfilter listen: {line}", file=sys.stderr)

    say(f"subscribing to {', '.join(sorted(topics))} on {pub}"
        f"{' with CurveZMQ' if curve else ''}; daemon info from {control}")
    with Subscriber(pub, topics, curve=curve) as sub:
        info = daemon_info(control, curve=curve)
        say(f"daemon {info.get('version')}, session {info.get('session')}, source "
            f"{info.get('source') or '(not open yet)'}" if info else
            f"no answer from {control} (yet): listening anyway")
        result = listen(sub, plugins, info, until_end=args.until_end, seconds=args.seconds,
                        say=say)
    return _listen_outcome(result, sub, pub, say)


def _listen_outcome(result, sub, pub: str, say) -> int:
    """The exit status of a listen, and the line that says why when it is not 0."""
    lost = {topic: n for topic, n in sub.lost_messages.items() if n}
    if result.handled == 0 and result.reason != "interrupted":
        say(f"received nothing from {pub}" + (f" in {result.detail}" if result.detail else ""))
        return 1
    if result.reason == "silent":
        say(f"the daemon went silent ({result.detail}) before the stream ended: stopped, killed or "
            "unreachable?")
        return 1
    if result.reason == "source.failed":
        say(f"the source failed: {result.detail}")
        return 1
    if result.reason == "source.stopped":
        say("the daemon was stopped before its source ended: the stream is not whole")
        return 1
    if sub.lost or lost:
        say(f"lost {sub.lost} cleaned frames ({', '.join(f'{n} on {t}' for t, n in lost.items())}"
            "): this subscriber fell behind")
        return 1
    return 0


def cmd_demo(args: argparse.Namespace, config: dict) -> int:
    from mocapfilter.daemon.listener import demo

    return demo(Path(args.plot), fast=args.fast, model=config["filter"]["model"])


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (status 2), as every other error of the command."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _rate(text: str) -> float:
    """A frame-rate flag: finite and within the rates recordings may have (1-1000 fps)."""
    try:
        return check_fps(text, None, None, repr(text))
    except MocapFormatError as exc:
        raise argparse.ArgumentTypeError(exc.reason) from None


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
    return value


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0-65535, got {text!r}")
    return port


def _subscribers(text: str) -> int:
    key = SCHEMA["daemon"]["wait_for_subscribers"]
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not key.low <= value <= key.high:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a count of {key.low:g}-{key.high:g}")
    return value


def _endpoint(bind: bool):
    """A flag type for a ZeroMQ endpoint the daemon binds (or a client connects to)."""
    def check(text: str) -> str:
        try:
            return check_endpoint(text, "endpoint", bind)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("endpoint: ")) from None
    return check


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    angles.add_argument("--fps", type=float, help="source frame rate, 1-1000 (AMC has none; "
                        "default: the CMU index.csv if found)")
    angles.add_argument("--kind", choices=KINDS, help="input format (default: from the file)")
    angles.add_argument("--arms", type=_arms, metavar=ARMS_METAVAR, help=ARMS_HELP)
    angles.add_argument("--source-rate", action="store_true",
                        help="keep the source frame rate instead of resampling to [stream].fps")
    angles.set_defaults(func=cmd_angles)

    clean = sub.add_parser(
        "clean", help="clean the elbows of an angle-stream CSV, AMC or BVH file",
        description="Fill gaps and remove jitter from both elbow angles. Writes the same format at "
                    "the input's own frames: an angle-stream CSV with the same rows, frame numbers "
                    "and times (and left_filled/right_filled columns), or a copy of the AMC/BVH in "
                    "which only the text of the elbow values changed.")
    clean.add_argument("input", nargs="+", help="angle-stream CSV, Kinect v2 CSV, AMC or BVH; "
                       "several, or a folder of them, to clean each into the folder -o names")
    clean.add_argument("-o", "--output", required=True,
                       help="output file (same format as input), or a folder for several inputs")
    which = clean.add_mutually_exclusive_group()
    which.add_argument("--model", help="shipped model name (offline, default, paper) or a model "
                       "folder (default: offline, the whole-take model for recorded files)")
    which.add_argument("--live", action="store_true",
                       help="the daemon's live model ([filter].model): what the daemon would have "
                            "published for this take")
    clean.add_argument("--asf", help="skeleton of an AMC file (default: the one .asf beside it)")
    clean.add_argument("--fps", type=float, help="source frame rate (AMC has none; 1-1000)")
    clean.add_argument("--kind", choices=KINDS, help="input format (default: from the file)")
    clean.add_argument("--arms", type=_arms, metavar=ARMS_METAVAR, help=ARMS_HELP)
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
    ev.add_argument("--kinect", help="folder of real Kinect v2 and v1 (PRECOG) CSVs to clean as well")
    ev.add_argument("--rgbd", help="an RGB-D folder (rgb/, depth/, associations.txt; depth / 5000 "
                    "= metres) whose elbows, through the pose + depth path, are cleaned as well")
    ev.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                    help="with --rgbd: the colour camera's intrinsics (pixels)")
    ev.add_argument("--update-cards", action="store_true",
                    help="write the held-out metrics into the shipped models' cards")
    ev.add_argument("--quick", action="store_true", help="tiny training (smoke test)")
    ev.set_defaults(func=cmd_eval)

    def daemon_endpoints(command: argparse.ArgumentParser, bind: bool = True) -> None:
        command.add_argument("--pub", type=_endpoint(bind), metavar="ENDPOINT",
                             help="data (PUB) endpoint (default: [network].pub)")
        command.add_argument("--control", type=_endpoint(bind), metavar="ENDPOINT",
                             help="control endpoint (default: [network].control)")

    run = sub.add_parser(
        "run", help="start the daemon with the source named in config.toml",
        description="Publish raw and cleaned elbow angles over ZeroMQ (see docs/protocol.md) until "
                    "SIGINT/SIGTERM; every frame already received is cleaned and published first.")
    daemon_endpoints(run)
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
    rp.add_argument("--fps", type=_rate, help="rate of an AMC recording (1-1000)")
    rp.add_argument("--keep-running", action="store_true",
                    help="keep serving the control socket after the recording ends")
    start = rp.add_mutually_exclusive_group()
    daemon_endpoints(rp)
    start.add_argument("--wait-for-subscribers", type=_subscribers, metavar="N",
                       help="start once N subscribers have connected, so they miss nothing "
                            "(default: [daemon].wait_for_subscribers, 0 = at once)")
    start.add_argument("--paused", action="store_true",
                       help='start only at a {"cmd": "start"} control request')
    rp.set_defaults(func=cmd_replay)

    ls = sub.add_parser(
        "listen", help="run subscriber plugins on a running daemon's stream",
        description="Subscribe to the daemon and feed every message to plugins. Built-in plugins: "
                    "print, jsonl, csv, amc, bvh, osc, plot (see docs/plugins.md); installed "
                    "packages add more through the mocapfilter.plugins entry points.")
    ls.add_argument("--plugin", action="append", nargs="+", metavar=("NAME", "KEY=VALUE"),
                    help="a plugin and its options, e.g. --plugin csv path=take.csv (repeatable; "
                         "default: print)")
    ls.add_argument("--pub", "--endpoint", dest="pub", type=_endpoint(bind=False),
                    metavar="ENDPOINT", help="the daemon's data endpoint (default: [network].pub)")
    ls.add_argument("--control", type=_endpoint(bind=False), metavar="ENDPOINT",
                    help="the daemon's control endpoint, for its info (default: [network].control)")
    ls.add_argument("--until-end", action="store_true",
                    help="exit when the source ends (or, failing that, when the daemon's heartbeat "
                         "stops: exit status 1)")
    ls.add_argument("--seconds", type=_positive, help="exit after this long (exit status 1 when "
                    "nothing came)")
    ls.add_argument("--server-key", help="curve: the daemon's public key file (with --client-key)")
    ls.add_argument("--client-key", help="curve: this client's secret key file (with --server-key)")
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
    rec.add_argument("--seconds", type=_positive, help="stop after this long")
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
    imp.add_argument("--depth-units-per-m", type=_positive, default=5000.0,
                     help="depth PNG value per metre (TUM and Bonn: 5000, the default)")
    imp.add_argument("--fps", type=_rate, help="nominal rate, 1-1000 (default: from the "
                     "timestamps)")
    imp.add_argument("--lossless-colour", action="store_true",
                     help="keep the colour files' own bytes (PNG) instead of JPEG q95: exact, but "
                          "2.5x larger and ~4x slower to replay")
    imp.set_defaults(func=cmd_import_rgbd)

    vw = sub.add_parser(
        "view", help="show an RGB-D session live in Foxglove: image, keypoints, raw + cleaned angles",
        description="Serve SESSION.mcap through the Foxglove SDK's WebSocket server: per frame the "
                    "colour image (/camera/color) with the arms' shoulder, elbow and wrist drawn "
                    "(/camera/keypoints), and the raw and cleaned elbow angles as the foxglove "
                    "plugin publishes them (docs/plugins.md). Pose, lifting and cleaning are the "
                    "daemon's. Starts when a client subscribes to /camera/color; exits at the end.")
    vw.add_argument("session", help="an RGB-D session (.mcap: record, import-rgbd)")
    vw.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    vw.add_argument("--port", type=_port, default=8765, help="WebSocket port (default 8765; 0 = any "
                    "free port, printed)")
    vw.add_argument("--fast", action="store_true", help="as fast as pose runs, not at the "
                    "recorded rate")
    vw.set_defaults(func=cmd_view)

    keys = sub.add_parser("keys", help="create CurveZMQ key pairs for [network].curve",
                          description="Write NAME.key (public) and NAME.key_secret (readable by "
                                      "you only) in FOLDER.")
    keys.add_argument("folder")
    keys.add_argument("names", nargs="+", help="e.g. server client (plain names: letters, digits, "
                      "'.', '_', '-')")
    keys.add_argument("--force", action="store_true", help="replace key files that exist")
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
    except ConfigError as exc:  # also a setting that fails at start (a key file)
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 2
    except (MocapFormatError, PluginError, ModelError, ValueError, OSError) as exc:
        log.debug("failed", exc_info=True)  # --log-level DEBUG shows where
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
