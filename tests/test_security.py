"""CurveZMQ key handling: the right key file in the right place, or a clear error."""

from __future__ import annotations

import pytest
import zmq

from mocapfilter.daemon.security import create_keys, make_client, make_server


def test_server_and_client_take_their_key_pairs_and_talk_encrypted(tmp_path):
    server_pub, server_secret = create_keys(tmp_path, "server")
    _, client_secret = create_keys(tmp_path, "client")
    ctx = zmq.Context()
    try:
        server, client = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
        make_server(server, server_secret)
        make_client(client, server_pub, client_secret)
        assert server.curve_server
        port = server.bind_to_random_port("tcp://127.0.0.1")
        client.setsockopt(zmq.SUBSCRIBE, b"")
        client.connect(f"tcp://127.0.0.1:{port}")
        for _ in range(100):  # until the handshake is done and the subscription arrived
            server.send(b"hello")
            if client.poll(50):
                break
        assert client.recv() == b"hello"
    finally:
        ctx.destroy(linger=0)


def test_a_public_key_file_where_a_secret_one_belongs_is_a_clear_error(tmp_path):
    server_pub, _ = create_keys(tmp_path, "server")
    client_pub, _ = create_keys(tmp_path, "client")
    ctx = zmq.Context()
    try:
        sock = ctx.socket(zmq.SUB)
        with pytest.raises(ValueError, match="holds no secret key"):
            make_client(sock, server_pub, client_pub)
        with pytest.raises(ValueError, match="holds no secret key"):
            make_server(sock, server_pub)
        with pytest.raises(FileNotFoundError, match="server_secret_key"):
            make_server(sock, tmp_path / "missing.key_secret")
    finally:
        ctx.destroy(linger=0)
