"""Benchmarks of the daemon: fast-replay throughput, publish-to-receive latency, CPU at 30 fps,
and (optionally) a soak test of resident memory; prints a table.

    .venv/bin/python bench/bench_daemon.py [--frames 60000] [--cpu-seconds 20] [--soak-minutes 0]

Goals (daemon issue): --fast replay through the daemon to a subscriber >= 20,000 frames/s;
publish-to-receive latency p99 < 1 ms on loopback; CPU of the daemon replaying at 30 fps < 5 % of
one core; over a 30-minute soak at 30 fps resident memory grows < 5 MB (run with --soak-minutes 30).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zmq

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.daemon.config import defaults  # noqa: E402
from mocapfilter.daemon.protocol import TOPIC_CLEAN, decode  # noqa: E402
from mocapfilter.daemon.service import Daemon  # noqa: E402
from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.replay.source import ReplaySource  # noqa: E402
from mocapfilter.skeleton.anglestream import AngleStream, write_angle_csv  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")


def long_take(path: Path, n: int) -> Path:
    t = np.arange(n) / 30.0
    left = 30 + 20 * np.sin(2 * np.pi * t / 1.1)
    left[np.random.default_rng(0).uniform(size=n) < 0.1] = np.nan
    write_angle_csv(AngleStream.from_angles(left, 60 - left, 30.0), path)
    return path


class FirstFrameClock:
    """A source that notes (time.monotonic) when its first frame leaves it. ReplaySource reads and
    parses its file when its first frame is asked for (about 1 s for 60,000 CSV rows here), so
    that moment, not the gate, is where "from the first frame leaving the source" starts."""

    def __init__(self, source: ReplaySource) -> None:
        self.source, self.name, self.source_fps = source, source.name, source.source_fps
        self.fast = source.fast
        self.first: float | None = None

    def frames(self, stop: threading.Event):
        for frame in self.source.frames(stop):
            if self.first is None:
                self.first = time.monotonic()
            yield frame


# The subscriber as its own process, as plugins are: it counts the cleaned frames and prints
# time.monotonic() (one clock for all processes) when the last one arrived.
SUBSCRIBER = """
import sys, time, zmq
sub = zmq.Context().socket(zmq.SUB)
sub.setsockopt(zmq.RCVHWM, 0)
sub.setsockopt_string(zmq.SUBSCRIBE, "angles.clean")
sub.connect(sys.argv[1])
n, received = int(sys.argv[2]), 0
print("ready", flush=True)
while received < n and sub.poll(10_000):
    sub.recv_multipart()
    received += 1
print(received, time.monotonic(), flush=True)
"""


def throughput(n: int, folder: Path, subscriber: str = "thread") -> dict[str, float]:
    """Frames/s through the daemon (in this process) to a subscriber on ``"thread"`` here (as
    this benchmark always measured) or in a child ``"process"``: ``rate`` from the first frame
    leaving the source to the last cleaned frame received, ``with_parse`` from the gate opening
    (the replay's file parse included, as this benchmark reported before 2026-12-13)."""
    config = defaults()
    config["network"].update(pub="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                             sndhwm=200_000)
    config["daemon"]["paused"] = True
    recording = long_take(folder / "long.csv", n)
    clock = FirstFrameClock(ReplaySource(recording, fast=True))
    daemon = Daemon(config, load_model("default"), lambda: clock)
    thread = threading.Thread(target=daemon.run, daemon=True)
    thread.start()
    daemon.ready.wait(10)
    if subscriber == "process":
        child = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, daemon.pub_endpoint, str(n)],
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        start = time.monotonic()
        daemon.start()
        count, end = child.stdout.readline().split()
        received, end = int(count), float(end)
        child.wait(10)
    else:
        sub = zmq.Context.instance().socket(zmq.SUB)
        sub.setsockopt(zmq.RCVHWM, 0)
        sub.setsockopt_string(zmq.SUBSCRIBE, TOPIC_CLEAN)
        sub.connect(daemon.pub_endpoint)
        time.sleep(0.3)
        received = 0
        start = time.monotonic()
        daemon.start()
        while received < n and sub.poll(10_000):
            sub.recv_multipart()
            received += 1
        end = time.monotonic()
        sub.close(0)
    daemon.request_stop()
    thread.join(10)
    first = clock.first if clock.first is not None else start
    return {"rate": received / (end - first), "with_parse": received / (end - start),
            "received": received}


def latency_and_cpu(seconds: float, folder: Path) -> tuple[np.ndarray, float]:
    """Replay the sample session in real time in a child process; per-message publish-to-receive
    latency (ms) at a subscriber here, and the child's CPU share of one core in steady state."""
    cfg = folder / "bench.toml"
    cfg.write_text('[network]\npub = "tcp://127.0.0.1:5581"\ncontrol = "tcp://127.0.0.1:5582"\n')
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt_string(zmq.SUBSCRIBE, "angles.")
    sub.connect("tcp://127.0.0.1:5581")
    proc = subprocess.Popen([sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg),
                             "--log-level", "WARNING", "replay", "--loop"], cwd=ROOT)
    latencies = []
    try:
        warm_until = time.monotonic() + 3.0  # imports and model loading are not the angle path
        while time.monotonic() < warm_until:
            if sub.poll(100):
                sub.recv_multipart()
        cpu0, wall0 = _cpu_seconds(proc.pid), time.monotonic()
        while time.monotonic() - wall0 < seconds:
            if sub.poll(100):
                frames = sub.recv_multipart()
                now = time.time()
                latencies.append((now - decode(frames)[1]["publish_time"]) * 1e3)
        cpu = (_cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - wall0)
    finally:
        proc.terminate()
        proc.wait(20)
        sub.close(0)
    return np.array(latencies), cpu


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def soak(minutes: float, folder: Path) -> tuple[float, float]:
    """Resident memory (MB) of a daemon replaying in a loop at 30 fps: after 1 minute and at the end."""
    cfg = folder / "soak.toml"
    cfg.write_text('[network]\npub = "tcp://127.0.0.1:5583"\ncontrol = "tcp://127.0.0.1:5584"\n')
    proc = subprocess.Popen([sys.executable, "-m", "mocapfilter.daemon.cli", "--config", str(cfg),
                             "--log-level", "WARNING", "replay", "--loop"], cwd=ROOT)
    try:
        time.sleep(60)
        first = _rss_mb(proc.pid)
        time.sleep(max(0.0, minutes * 60 - 60))
        last = _rss_mb(proc.pid)
    finally:
        proc.terminate()
        proc.wait(20)
    return first, last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60_000)
    parser.add_argument("--cpu-seconds", type=float, default=20.0)
    parser.add_argument("--soak-minutes", type=float, default=0.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        here = throughput(args.frames, folder, "thread")
        apart = throughput(args.frames, folder, "process")
        if args.cpu_seconds <= 0:  # throughput only
            lat, cpu = np.full(1, np.nan), np.nan
        else:
            lat, cpu = latency_and_cpu(args.cpu_seconds, folder)
        rows = [("replay --fast to a subscriber thread", f"{here['rate']:,.0f} frames/s "
                 f"({here['received']} frames)", ">= 20,000"),
                ("  the same, file parse included", f"{here['with_parse']:,.0f} frames/s", ""),
                ("replay --fast to a subscriber process", f"{apart['rate']:,.0f} frames/s "
                 f"({apart['received']} frames)", ">= 20,000"),
                ("  the same, file parse included", f"{apart['with_parse']:,.0f} frames/s", ""),
                ("publish -> receive latency, median", f"{np.median(lat):.3f} ms", ""),
                ("publish -> receive latency, p99", f"{np.percentile(lat, 99):.3f} ms", "< 1 ms"),
                ("daemon CPU replaying at 30 fps", f"{cpu * 100:.1f} % of one core", "< 5 %")]
        if args.soak_minutes:
            first, last = soak(args.soak_minutes, folder)
            rows.append((f"RSS growth, minute 1 -> {args.soak_minutes:g}",
                         f"{last - first:+.1f} MB ({first:.0f} -> {last:.0f} MB)", "< 5 MB"))
    print(f"| {'measure':<37} | {'result':<30} | {'goal':<9} |")
    print(f"|{'-' * 39}|{'-' * 32}|{'-' * 11}|")
    for name, result, goal in rows:
        print(f"| {name:<37} | {result:<30} | {goal:<9} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
