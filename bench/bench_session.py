"""Benchmark: RGB-D sessions on the Bonn excerpt: depth codecs, import, write and read speed; prints tables.

    .venv/bin/python bench/bench_session.py [--frames 30]

Depth: 16-bit frames stored raw in an LZ4 chunk (what a session does) against 16-bit PNG, bytes and
encode/decode ms per frame. Sessions: the excerpt imported with JPEG colour (the default) and with
the original PNG bytes (``--lossless-colour``): file size, import time, and read time per frame
(``SessionReader.frames``: record parsing and image decoding, what a replay pays per frame).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import lz4.frame
import numpy as np

from mocapfilter.replay.rgbd_import import associations, import_rgbd  # noqa: E402
from mocapfilter.replay.session import SessionReader  # noqa: E402
from mocapfilter.skeleton.lift import Intrinsics  # noqa: E402

BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"
BONN_K = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098)


def per_frame_ms(fn, items) -> tuple[list, float]:
    start = time.perf_counter()
    out = [fn(x) for x in items]
    return out, (time.perf_counter() - start) / len(items) * 1000


def depth_codecs(frames: int) -> None:
    depths = [cv2.imread(str(p.depth), cv2.IMREAD_UNCHANGED) for p in associations(BONN)[:frames]]
    shape = depths[0].shape
    codecs = {
        "raw in LZ4 (session)": (lambda d: lz4.frame.compress(d.tobytes()),
                                 lambda b: np.frombuffer(lz4.frame.decompress(b), np.uint16).reshape(shape)),
        "16-bit PNG, level 1": (lambda d: cv2.imencode(".png", d, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1],
                                lambda b: cv2.imdecode(b, cv2.IMREAD_UNCHANGED)),
    }
    print(f"depth, {frames} frames 640x480 uint16 (raw {depths[0].nbytes:,} bytes)")
    print(f"{'codec':<24} {'bytes':>9} {'encode ms':>10} {'decode ms':>10} {'lossless':>9}")
    for name, (enc, dec) in codecs.items():
        blobs, enc_ms = per_frame_ms(enc, depths)
        back, dec_ms = per_frame_ms(dec, blobs)
        same = all(np.array_equal(a, b) for a, b in zip(depths, back, strict=True))
        size = int(np.mean([len(b) for b in blobs]))
        print(f"{name:<24} {size:>9,} {enc_ms:>10.2f} {dec_ms:>10.2f} {str(same):>9}")


def sessions() -> None:
    print(f"\nsessions of the whole excerpt ({len(associations(BONN))} frames)")
    print(f"{'colour':<22} {'MB':>7} {'import ms/frame':>16} {'read ms/frame':>14}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, lossless in (("JPEG q95 (default)", False), ("PNG bytes (lossless)", True)):
            path = Path(tmp) / f"{lossless}.mcap"
            start = time.perf_counter()
            n = import_rgbd(BONN, path, BONN_K, lossless_colour=lossless)
            import_ms = (time.perf_counter() - start) / n * 1000
            start = time.perf_counter()
            count = sum(1 for _ in SessionReader(path).frames())
            read_ms = (time.perf_counter() - start) / count * 1000
            print(f"{name:<22} {path.stat().st_size / 1e6:>7.1f} {import_ms:>16.2f} {read_ms:>14.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="depth frames for the codec table")
    args = parser.parse_args()
    if not (BONN / "associations.txt").exists():
        sys.exit(f"{BONN} is absent")
    depth_codecs(args.frames)
    sessions()


if __name__ == "__main__":
    main()
