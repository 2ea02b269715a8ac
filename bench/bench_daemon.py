"""Benchmarks of the daemon: fast-replay throughput, publish-to-receive latency, CPU at 30 fps,
and (optionally) a soak test of resident memory; prints a table.

    .venv/bin/python bench/bench_daemon.py [--frames 60000] [--cpu-seconds 20] [--soak-minutes 0]

Against another checkout, alternately in one run, ratio first (issue 14: fast replay >= 1.5x
55b7061's frames/s to a subscriber in another process; memory flat in the take's length), and
the lossless check of issue 12 (every frame of a default-config `replay --fast`, in order, equal
to the batch cleaning, at a plain pyzmq subscriber process):

    git archive 55b7061 | tar -x -C /tmp/base
    .venv/bin/python bench/bench_daemon.py --baseline /tmp/base --runs 5 --frames 40000 \
        --lossless-runs 10 --cpu-seconds 0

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
from typing import Any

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


# A plain pyzmq subscriber process (docs/protocol.md, nothing of mocapfilter): with a file named,
# both angle topics and every message kept for it; else the cleaned angles only, counted as fast
# as it can. On stdout the cleaned count and their rate from its first message to its last one.
PLAIN_SUBSCRIBER = """
import sys, time, zmq
sub = zmq.Context().socket(zmq.SUB)
sub.setsockopt(zmq.RCVHWM, 0)
for topic in ("angles." if len(sys.argv) > 2 else "angles.clean", "event"):
    sub.setsockopt_string(zmq.SUBSCRIBE, topic)
sub.connect(sys.argv[1])
print("ready", flush=True)
clean, first, last, kept = 0, None, None, []
while sub.poll(60_000):
    topic, payload = sub.recv_multipart()
    now = time.monotonic()
    first = first or now
    if len(sys.argv) > 2:
        kept.append(topic + b" " + payload)
    if topic == b"angles.clean":
        clean, last = clean + 1, now
    elif topic == b"event" and b'"source.ended"' in payload:
        break
if kept:
    open(sys.argv[2], "wb").write(b"\\n".join(kept))
print(clean, (clean - 1) / (last - first) if clean > 1 else 0.0, flush=True)
"""


# The transport's reference: a plain pyzmq publisher process sending the messages of a real
# replay (captured, every topic, in order) as fast as it can, once its subscriber is there (XPUB
# sees the subscription), with the same two-part sends; then the source.ended event.
BARE_PUBLISHER = """
import sys, zmq
pub = zmq.Context().socket(zmq.XPUB)
pub.setsockopt(zmq.SNDHWM, 0)
pub.bind(sys.argv[1])
messages = [line.split(b" ", 1) for line in open(sys.argv[2], "rb").read().splitlines()]
topics = set()
while len(topics) < 2:  # angles.clean and event
    topics.add(pub.recv())
send = pub.send
for topic, payload in messages:
    send(topic, zmq.SNDMORE)
    send(payload)
pub.send_multipart([b"event", b'{"event": "source.ended"}'])
pub.close(linger=-1)
"""


def bare_transport(messages: Path, folder: Path) -> float:
    """Frames/s at the plain subscriber process of :data:`BARE_PUBLISHER` sending ``messages``."""
    pub = f"tcp://127.0.0.1:{_free_port()}"
    sub = subprocess.Popen([sys.executable, "-c", PLAIN_SUBSCRIBER, pub], stdout=subprocess.PIPE,
                           text=True)
    assert sub.stdout.readline().strip() == "ready"
    publisher = subprocess.Popen([sys.executable, "-c", BARE_PUBLISHER, pub, str(messages)])
    _, rate = sub.stdout.readline().split()
    sub.wait(60)
    publisher.wait(60)
    return float(rate)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _namespaced(checkout: Path) -> bool:
    """Whether ``checkout`` installs as ``mocapfilter.daemon`` (from be0b2c4 on) or as top-level
    ``daemon``, ``models``, ... (older commits such as issue 14's 231eab7)."""
    return "from mocapfilter." in (checkout / "daemon" / "cli.py").read_text()


def _tree(checkout: Path, folder: Path) -> Path:
    """A PYTHONPATH folder whose ``mocapfilter`` package is ``checkout``'s (links to its four
    package folders, the layout the editable install maps); an older checkout is its own."""
    if not _namespaced(checkout):
        return checkout.resolve()
    tree = folder / "tree" / checkout.name / "mocapfilter"
    tree.mkdir(parents=True, exist_ok=True)
    for name in ("daemon", "skeleton", "models", "replay"):
        link = tree / name
        if not link.exists():
            link.symlink_to((checkout / name).resolve(), target_is_directory=True)
    return tree.parent


def _namespaced_tree(tree: Path) -> bool:
    return (tree / "mocapfilter").is_dir()


def replay_process(recording: Path, folder: Path, tree: Path | None, extra_config: str = "",
                   gate: bool = True, keep: bool = False) -> dict[str, Any]:
    """`mocapfilter replay RECORDING --fast` as its own process (``tree``: another checkout's
    code), a plain subscriber process connected first; its cleaned frames and their rate, the
    daemon's peak RSS and exit status, and the file of what the subscriber got."""
    pub, control = f"tcp://127.0.0.1:{_free_port()}", f"tcp://127.0.0.1:{_free_port()}"
    config = folder / "replay.toml"
    config.write_text(f'[network]\npub = "{pub}"\ncontrol = "{control}"\n{extra_config}')
    got = folder / "got.txt"
    env = os.environ | ({"PYTHONPATH": str(tree)} if tree is not None else {})
    sub = subprocess.Popen([sys.executable, "-c", PLAIN_SUBSCRIBER, pub, *([str(got)] if keep
                                                                             else [])],
                           stdout=subprocess.PIPE, text=True)
    assert sub.stdout.readline().strip() == "ready"
    args = ["--wait-for-subscribers", "1"] if gate else []  # an older daemon has no start gate
    cli = "daemon.cli" if tree is not None and not _namespaced_tree(tree) else "mocapfilter.daemon.cli"
    daemon = subprocess.Popen([sys.executable, "-m", cli, "--config",
                               str(config), "--log-level", "WARNING", "replay", str(recording),
                               "--fast", *args], env=env, cwd=folder)
    clean, rate = sub.stdout.readline().split()
    sub.wait(60)
    deadline = time.monotonic() + 60
    while (done := os.wait4(daemon.pid, os.WNOHANG))[0] == 0:  # its rusage when it exits
        if time.monotonic() > deadline:
            daemon.kill()
        time.sleep(0.05)
    _, status, usage = done
    daemon.returncode = os.waitstatus_to_exitcode(status)
    return {"clean": int(clean), "rate": float(rate), "rss_mb": usage.ru_maxrss / 1024,
            "cpu_s": usage.ru_utime + usage.ru_stime, "code": daemon.returncode, "got": got}


def alternate(baseline: Path, n: int, runs: int, folder: Path) -> list[tuple[str, str, str]]:
    """This tree and ``baseline`` in turn, ``runs`` times each, on the same take and config
    (sndhwm 200,000, so the older daemon loses nothing either): the ratio of the median rates at
    the subscriber, and of the daemons' CPU per frame (their start, measured on a 30-frame take,
    taken out; the file's parse is in it), and their peak RSS at 1x and 4x the take."""
    recording = long_take(folder / "alt.csv", n)
    tiny = long_take(folder / "tiny.csv", 30)
    tree = _tree(baseline, folder)
    same = "sndhwm = 200000\n"
    sides = {"here": None, "base": tree}
    gated = {"here": True, "base": "--wait-for-subscribers" in (baseline / "daemon" / "cli.py").read_text()}
    runs_of: dict[str, list[dict[str, Any]]] = {name: [] for name in sides}
    start_cpu: dict[str, list[float]] = {name: [] for name in sides}
    # the transport's reference, in turn with the two trees: this tree's messages of a replay of
    # the same take, sent by bare pyzmq to the same subscriber
    captured = folder / "captured.txt"
    replay_process(recording, folder, None, same, keep=True)["got"].rename(captured)
    bare = []
    for k in range(runs):
        bare.append(bare_transport(captured, folder))
        for name in (("here", "base") if k % 2 == 0 else ("base", "here")):
            out = replay_process(recording, folder, sides[name], same, gate=gated[name])
            assert out["clean"] == n, f"{name} run {k}: {out['clean']} of {n} cleaned frames"
            runs_of[name].append(out)
            if k < 3:
                start_cpu[name].append(replay_process(tiny, folder, sides[name], same,
                                                      gate=gated[name])["cpu_s"])
    rate = {name: [r["rate"] for r in runs_of[name]] for name in sides}
    here, base = (float(np.median(rate[x])) for x in sides)
    bare_rate = float(np.median(bare))
    cpu = {name: (float(np.median([r["cpu_s"] for r in runs_of[name]]))
                  - float(np.median(start_cpu[name]))) / n * 1e6 for name in sides}
    long = long_take(folder / "long4x.csv", 4 * n)
    rss4 = {name: replay_process(long, folder, sides[name], same, gate=gated[name])["rss_mb"]
            for name in sides}
    rss = {name: float(np.median([r["rss_mb"] for r in runs_of[name]])) for name in sides}
    load = os.getloadavg()[0]
    return [
        (f"replay --fast to a subscriber process: this tree / {baseline}",
         f"{here / base:.2f}x ({here:,.0f} vs {base:,.0f} frames/s; runs "
         f"{min(rate['here']):,.0f}-{max(rate['here']):,.0f} vs "
         f"{min(rate['base']):,.0f}-{max(rate['base']):,.0f})",
         f">= 1.5x (median of {runs} alternating runs, {n:,} frames, load {load:.1f})"),
        ("  this tree / bare pyzmq sending the same messages to the same subscriber",
         f"{here / bare_rate:.2f}x ({here:,.0f} vs {bare_rate:,.0f} frames/s; runs "
         f"{min(bare):,.0f}-{max(bare):,.0f})",
         f"1.5x {baseline}'s rate is {1.5 * base / bare_rate:.2f}x bare pyzmq's"),
        (f"  daemon CPU per frame: {baseline} / this tree",
         f"{cpu['base'] / cpu['here']:.2f}x ({cpu['here']:.1f} vs {cpu['base']:.1f} us)",
         "start-up taken out, file parse in"),
        ("  daemon peak RSS, this tree", f"{rss['here']:.0f} MB ({n:,} frames), "
         f"{rss4['here']:.0f} MB ({4 * n:,})", "flat in the take's length"),
        (f"  daemon peak RSS, {baseline}", f"{rss['base']:.0f} MB ({n:,} frames), "
         f"{rss4['base']:.0f} MB ({4 * n:,})", ""),
    ]


def lossless(n: int, runs: int, folder: Path) -> tuple[str, str, str]:
    """Issue 12's done-when: `replay --fast` with the default config (only the ports moved), a
    plain subscriber process; every raw and cleaned frame in order, the cleaned ones equal to
    ``mocapfilter clean --live`` of the same 30-fps CSV (``clean30``: the streaming cleaner) within
    KERNEL_TOLERANCE (the daemon feeds the float32 kernel blocks of other sizes, whose sums may
    round differently), in how many of ``runs``; and the largest difference seen."""
    import json

    from mocapfilter.models.cleanfile import clean30
    from mocapfilter.models.kernel import KERNEL_TOLERANCE
    from mocapfilter.skeleton.anglestream import read_angle_csv

    recording = long_take(folder / "lossless.csv", n)
    stream = read_angle_csv(recording)
    want = clean30(load_model("default"), np.column_stack([stream.left, stream.right]))[0]
    whole, largest = 0, 0.0
    for _ in range(runs):
        out = replay_process(recording, folder, None, keep=True)
        raw, clean = [], []
        for line in out["got"].read_bytes().splitlines():
            topic, payload = line.split(b" ", 1)
            if topic == b"angles.raw":
                raw.append(json.loads(payload)["seq"])
            elif topic == b"angles.clean":
                clean.append(json.loads(payload))
        got = np.array([[p["left"]["angle"], p["right"]["angle"]] for p in clean], dtype=float)
        ordered = (out["code"] == 0 and raw == list(range(n))
                   and [p["seq"] for p in clean] == list(range(n)))
        if ordered:
            largest = max(largest, float(np.nanmax(np.abs(got - want))))
            whole += bool(np.allclose(got, want, rtol=0, atol=KERNEL_TOLERANCE, equal_nan=True))
    return ("replay --fast, default config: whole, in order, = clean --live within "
            f"{KERNEL_TOLERANCE:g} deg", f"{whole} of {runs} runs ({n:,} frames; largest "
            f"difference {largest:.1e} deg)", f"{runs} of {runs}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60_000)
    parser.add_argument("--cpu-seconds", type=float, default=20.0)
    parser.add_argument("--soak-minutes", type=float, default=0.0)
    parser.add_argument("--baseline", type=Path, help="another checkout's root (its daemon/, "
                        "skeleton/, models/, replay/) to compare with, alternately")
    parser.add_argument("--runs", type=int, default=5, help="alternating runs per side")
    parser.add_argument("--lossless-runs", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        first: list[tuple[str, str, str]] = []
        if args.baseline is not None:
            first += alternate(args.baseline, args.frames, args.runs, folder)
        if args.lossless_runs:
            first.append(lossless(args.frames, args.lossless_runs, folder))
        if first:
            _table(first)
        if args.baseline is not None or args.lossless_runs:
            return 0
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
    _table(rows)
    return 0


def _table(rows: list[tuple[str, str, str]]) -> None:
    widths = [max(len(r[i]) for r in [("measure", "result", "goal"), *rows]) for i in range(3)]
    print("| " + " | ".join(h.ljust(w) for h, w in zip(("measure", "result", "goal"), widths,
                                                         strict=True)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in rows:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |")


if __name__ == "__main__":
    sys.exit(main())
