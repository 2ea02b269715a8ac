"""The ``mocapfilter`` command line."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from daemon.config import ConfigError, load_config
from skeleton.anglestream import AngleStream, format_angle_csv
from skeleton.errors import MocapFormatError
from skeleton.sources import KINDS, native_stream, to_rate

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
    except OSError as exc:
        print(f"mocapfilter: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
