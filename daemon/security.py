"""CurveZMQ keys and the authenticator: encryption and client authentication beyond loopback."""

from __future__ import annotations

from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator


def create_keys(folder: str | Path, name: str) -> tuple[Path, Path]:
    """A key pair ``NAME.key`` (public) and ``NAME.key_secret`` in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    public, secret = zmq.auth.create_certificates(str(folder), name)
    return Path(public), Path(secret)


def start_authenticator(context: zmq.Context, authorized_keys: str | Path) -> ThreadAuthenticator:
    """Allow only clients whose public key file is in ``authorized_keys`` (any address)."""
    folder = Path(authorized_keys)
    if not folder.is_dir():
        raise FileNotFoundError(f"[network].authorized_keys: no folder {folder}")
    auth = ThreadAuthenticator(context)
    auth.start()
    auth.configure_curve(domain="*", location=str(folder))
    return auth


def _key_pair(path: str | Path) -> tuple[bytes, bytes]:
    """(public, secret) from a ``.key_secret`` file; a public-only file is a clear error."""
    public, secret = zmq.auth.load_certificate(str(path))
    if secret is None:
        raise ValueError(f"{path} holds no secret key (use the .key_secret file)")
    return public, secret


def make_server(socket: zmq.Socket, secret_key_file: str | Path) -> None:
    """Turn ``socket`` into a CurveZMQ server with the daemon's key pair."""
    path = Path(secret_key_file)
    if not path.is_file():
        raise FileNotFoundError(f"[network].server_secret_key: no file {path}")
    socket.curve_publickey, socket.curve_secretkey = _key_pair(path)
    socket.curve_server = True


def make_client(socket: zmq.Socket, server_public_file: str | Path,
                client_secret_file: str | Path) -> None:
    """Turn ``socket`` into a CurveZMQ client of the server whose public key file is given."""
    socket.curve_serverkey, _ = zmq.auth.load_certificate(str(server_public_file))
    socket.curve_publickey, socket.curve_secretkey = _key_pair(client_secret_file)
