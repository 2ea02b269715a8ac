"""Honest exits and words: every daemon-side command that did not do its job exits non-zero with
one line naming the file, line, flag or config key (never a traceback); config endpoints and
CurveZMQ settings are checked; `listen` says what it connects to and what is wrong; keys are
private, never overwritten silently, and stay in their folder."""

from __future__ import annotations

import logging
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zmq
import zmq.auth

from mocapfilter.daemon.cli import main
from mocapfilter.daemon.config import ConfigError, load_config
from mocapfilter.daemon.security import create_keys
from tests.daemonkit import Running, config_for, free_port
from tests.modelkit import shipped_copies


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("m")
    shipped_copies(folder)
    return folder / "default"


def cfg(tmp_path: Path, model_dir: Path, extra: str = "", ports: bool = True) -> Path:
    path = tmp_path / "c.toml"
    net = ('[network]\npub = "tcp://127.0.0.1:*"\ncontrol = "tcp://127.0.0.1:*"\n' if ports
           else "")
    path.write_text(f'[filter]\nmodel = "{model_dir}"\n{net}{extra}')
    return path


def one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith(("INFO ", "WARNING "))]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------ replay


def truncated_session(tmp_path: Path) -> Path:
    from tests.test_edges import synthetic_session

    path = synthetic_session(tmp_path / "cut.mcap", 4)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    return path


def written(name: str, text: str):
    def make(folder: Path) -> Path:
        (folder / name).write_text(text)
        return folder / name
    return make


@pytest.mark.parametrize("make, words", [
    (lambda d: d / "absent.csv", "no recording"),
    (written("junk.bvh", "HIERARCHY\nnonsense\n"), "junk.bvh"),
    (written("back.jsonl", '{"schema":1,"seq":0,"capture_time":1.0,"left":{},"right":{}}\n'
                           '{"schema":1,"seq":1,"capture_time":0.5,"left":{},"right":{}}\n'),
     "back.jsonl:2: capture_time 0.5 does not increase"),
    (truncated_session, "cut.mcap: cut off mid-frame"),
])
def test_replay_fails_when_its_source_fails(tmp_path, model_dir, capsys, make, words):
    path = make(tmp_path)
    code = main(["--config", str(cfg(tmp_path, model_dir)), "--log-level", "WARNING", "replay",
                 str(path), "--fast"])
    line = one_line(capsys.readouterr().err)
    assert code == 1 and "mocapfilter replay: the source failed" in line and words in line


def test_a_busy_port_names_the_endpoint_and_the_key(tmp_path, model_dir, capsys):
    ctx = zmq.Context()
    holder = ctx.socket(zmq.PUB)
    port = holder.bind_to_random_port("tcp://127.0.0.1")
    try:
        code = main(["--config", str(cfg(tmp_path, model_dir)), "--log-level", "WARNING", "replay",
                     "--fast", "--control", f"tcp://127.0.0.1:{port}"])
    finally:
        ctx.destroy(linger=0)
    line = one_line(capsys.readouterr().err)
    assert code == 1 and f"[network].control 'tcp://127.0.0.1:{port}'" in line
    assert "Address already in use" in line and "--control" in line


@pytest.mark.parametrize("args, words", [
    (["--fps", "0.001"], "argument --fps: '0.001' gives 0.001 frames per second"),
    (["--fps", "-30"], "argument --fps"),
    (["--fps", "nan"], "argument --fps"),
    (["--pub", "tcp://127.0.0.1:70000"], "port 70000 is not in 1-65535"),
    (["--pub", "tcp://127.0.0.1:-1"], "is not a ZeroMQ endpoint"),
    (["--pub", ""], "is not a ZeroMQ endpoint"),
    (["--wait-for-subscribers", "-1"], "expected a count of 0-1000"),
    (["--wait-for-subscribers", "1", "--paused"], "not allowed with argument"),
])
def test_bad_replay_flags_are_one_line_naming_the_flag(tmp_path, model_dir, capsys, args, words):
    with pytest.raises(SystemExit) as info:
        main(["--config", str(cfg(tmp_path, model_dir)), "replay", *args])
    line = one_line(capsys.readouterr().err)
    assert info.value.code == 2 and words in line


def test_run_and_listen_take_pub_and_control_too(tmp_path, model_dir, capsys):
    for command in ("run", "listen"):
        with pytest.raises(SystemExit) as info:
            main(["--config", str(cfg(tmp_path, model_dir)), command, "--pub", "tcp://x:0"])
        assert info.value.code == 2 and "port 0 is not in 1-65535" in capsys.readouterr().err


# ------------------------------------------------------------------ config


@pytest.mark.parametrize("body, words", [
    ('pub = "tcp://127.0.0.1:70000"', "[network].pub: 'tcp://127.0.0.1:70000': port 70000"),
    ('pub = "tcp://127.0.0.1:-1"', "[network].pub: 'tcp://127.0.0.1:-1' is not a ZeroMQ endpoint"),
    ('control = ""', "[network].control: '' is not a ZeroMQ endpoint"),
    ('pub = "tcp://127.0.0.1:5590"\ncontrol = "tcp://127.0.0.1:5590"', "they must differ"),
    ('curve = true\nserver_secret_key = "k.key_secret"', "[network].authorized_keys is empty"),
    ('curve = true\nauthorized_keys = "keys"', "[network].server_secret_key is empty"),
])
def test_network_settings_are_checked_together(tmp_path, body, words):
    path = tmp_path / "bad.toml"
    path.write_text(f"[network]\n{body}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert words in str(err.value) and str(path) in str(err.value)


def test_a_public_key_given_as_the_secret_key_is_a_config_error(tmp_path, model_dir, capsys):
    public, _ = create_keys(tmp_path / "keys", "server")
    create_keys(tmp_path / "authorized", "client")
    extra = (f'curve = true\nserver_secret_key = "{public}"\n'
             f'authorized_keys = "{tmp_path / "authorized"}"\n')
    code = main(["--config", str(cfg(tmp_path, model_dir, extra)), "replay", "--fast"])
    line = one_line(capsys.readouterr().err)
    assert code == 2 and "[network].server_secret_key" in line and "holds no secret key" in line


def test_binding_beyond_loopback_without_curve_warns(tmp_path, caplog):
    model = shipped_copies(tmp_path)["default"]
    config = config_for(fast=False, network={"pub": "tcp://0.0.0.0:*"})
    caplog.set_level(logging.WARNING, logger="mocapfilter.daemon.service")
    with Running(config, model):
        pass
    assert "[network].pub tcp://0.0.0.0:* is reachable beyond this machine without CurveZMQ" \
        in caplog.text


# ------------------------------------------------------------------ listen


def test_listen_refuses_half_a_curve_setup(capsys):
    for flag in ("--server-key", "--client-key"):
        assert main(["listen", flag, "x.key"]) == 2
        assert "needs both --server-key" in one_line(capsys.readouterr().err)


def test_listen_with_nothing_to_hear_says_why_and_fails(capsys):
    pub = f"tcp://127.0.0.1:{free_port()}"
    code = main(["listen", "--seconds", "3.4", "--pub", pub,
                 "--control", f"tcp://127.0.0.1:{free_port()}"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert "subscribing to angles.clean, event on " + pub in err  # what it connects to
    assert f"nothing received from {pub} for 3 s: is a daemon running there" in err
    assert "--server-key and --client-key" in err  # the other likely cause
    assert err.strip().splitlines()[-1] == f"mocapfilter listen: received nothing from {pub}"


def test_listen_until_end_stops_when_the_heartbeat_does(tmp_path, model_dir, capsys):
    """A daemon killed mid-stream (SIGKILL: no last event) ends `listen --until-end` with status 1
    once its heartbeat has been missing for 3 s, the plugins' files written."""
    pub, control = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    config = cfg(tmp_path, model_dir, "[network]\nheartbeat_s = 0.2\n", ports=False)
    daemon = subprocess.Popen([sys.executable, "-m", "mocapfilter.daemon.cli", "--config",
                               str(config), "replay", "--loop", "--pub", pub, "--control", control],
                              stderr=subprocess.DEVNULL)
    out = tmp_path / "x.csv"

    def kill_mid_stream() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
                not out.is_file() or len(out.read_text().splitlines()) < 5):
            time.sleep(0.05)
        daemon.kill()

    try:
        threading.Thread(target=kill_mid_stream, daemon=True).start()
        start = time.monotonic()
        code = main(["listen", "--until-end", "--plugin", "csv", f"path={tmp_path / 'x.csv'}",
                     "--pub", pub, "--control", control])
        took = time.monotonic() - start
    finally:
        daemon.kill()
        daemon.wait(10)
    err = capsys.readouterr().err
    assert code == 1 and "the daemon went silent (nothing for 3 s)" in err, err
    assert took < 30 and len(out.read_text().splitlines()) >= 5


def test_listen_until_end_says_so_when_the_daemon_is_stopped_first(tmp_path, capsys):
    model = shipped_copies(tmp_path)["default"]
    with Running(config_for(fast=False, source={"loop": True}), model) as daemon:
        threading.Timer(1.0, daemon.request_stop).start()
        code = main(["listen", "--until-end", "--pub", daemon.pub_endpoint, "--control",
                     daemon.control_endpoint])
    assert code == 1 and "stopped before its source ended" in capsys.readouterr().err


def test_listen_until_end_of_a_whole_replay_exits_0(tmp_path, model_dir, capsys):
    model = shipped_copies(tmp_path)["default"]
    config = config_for(daemon={"wait_for_subscribers": 1})
    with Running(config, model) as daemon:
        code = main(["listen", "--until-end", "--plugin", "csv", f"path={tmp_path / 'x.csv'}",
                     "--pub", daemon.pub_endpoint, "--control", daemon.control_endpoint])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"session {daemon.session}" in err and "source replay:sample_session.jsonl" in err


# ------------------------------------------------------------------ keys


def test_keys_are_private_never_silently_overwritten_and_stay_in_their_folder(tmp_path, capsys):
    folder = tmp_path / "keys"
    assert main(["keys", str(folder), "server", "client"]) == 0
    secret = folder / "server.key_secret"
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(folder / "server.key").st_mode) == 0o644
    public_key, secret_key = zmq.auth.load_certificate(str(secret))
    assert secret_key is not None and zmq.auth.load_certificate(str(folder / "server.key")) == (
        public_key, None)
    before = secret.read_bytes()
    capsys.readouterr()
    assert main(["keys", str(folder), "server"]) == 1
    assert "server.key exists" in one_line(capsys.readouterr().err) and secret.read_bytes() == before
    assert main(["keys", str(folder), "server", "--force"]) == 0 and secret.read_bytes() != before
    for name in ("../outside", "/tmp/abs", "a/b", ".."):
        assert main(["keys", str(folder), name]) == 1
        assert "use a plain name" in one_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keys"]


def test_import_rgbd_refuses_zero_depth_units(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["import-rgbd", str(tmp_path), "-o", str(tmp_path / "x.mcap"), "--intrinsics", "1",
              "1", "1", "1", "--depth-units-per-m", "0"])
    assert info.value.code == 2
    assert "--depth-units-per-m: '0': expected a positive number" in capsys.readouterr().err


def test_no_traceback_from_the_daemon_commands_run_as_processes(tmp_path, model_dir):
    """The same failures through the installed entry point, as a user meets them."""
    config = cfg(tmp_path, model_dir, ports=False)
    config.write_text(config.read_text() + '[network]\npub = "tcp://127.0.0.1:70000"\n')
    for args in (["replay"], ["listen", "--seconds", "1"]):
        proc = subprocess.run([sys.executable, "-m", "mocapfilter.daemon.cli", "--config",
                               str(config), *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "port 70000 is not in 1-65535" in one_line(proc.stderr)
