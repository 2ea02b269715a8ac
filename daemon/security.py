"""CurveZMQ keys and the authenticator: encryption and client authentication beyond loopback."""

from __future__ import annotations

import os
import re
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

KEY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
# The certificate format zmq.auth writes and reads (ZPL), without its world-readable open().
KEY_FILE = """#   ZeroMQ CURVE {kind} Certificate (mocapfilter keys){warning}

metadata
curve
    public-key = "{public}"
{secret}"""


def create_keys(folder: str | Path, name: str, force: bool = False) -> tuple[Path, Path]:
    """A key pair ``NAME.key`` (public) and ``NAME.key_secret`` (mode 0600 from its creation on:
    never readable by others, not even for a moment) in ``folder``. ``name`` is a plain name, so
    both files stay in ``folder``; existing files are an error unless ``force``."""
    if not KEY_NAME.fullmatch(name) or ".." in name:
        raise ValueError(f"key name {name!r}: use a plain name (letters, digits, '.', '_', '-'); "
                         f"the files go in {folder}")
    folder = Path(folder)
    public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
    if not force:
        for path in (public, secret):
            if path.exists() or path.is_symlink():
                raise FileExistsError(f"{path} exists: keep it, or pass --force to replace the "
                                      "pair")
    folder.mkdir(parents=True, exist_ok=True)
    public_key, secret_key = (k.decode("ascii") for k in zmq.curve_keypair())
    _write(public, 0o644, KEY_FILE.format(kind="Public", warning="", public=public_key, secret=""))
    _write(secret, 0o600, KEY_FILE.format(
        kind="**Secret**", warning="\n#   DO NOT PROVIDE THIS FILE TO OTHER USERS.",
        public=public_key, secret=f'    secret-key = "{secret_key}"\n'))
    return public, secret


def _write(path: Path, mode: int, text: str) -> None:
    """Write ``path`` anew with ``mode`` from its creation on (a link there is replaced, never
    followed)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, mode)  # what the umask took from the public file's mode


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
    try:
        socket.curve_publickey, socket.curve_secretkey = _key_pair(path)
    except (OSError, ValueError) as exc:  # a public key file, a file that is no key at all
        raise ValueError(f"[network].server_secret_key: {exc}") from None
    socket.curve_server = True


def make_client(socket: zmq.Socket, server_public_file: str | Path,
                client_secret_file: str | Path) -> None:
    """Turn ``socket`` into a CurveZMQ client of the server whose public key file is given."""
    socket.curve_serverkey, _ = zmq.auth.load_certificate(str(server_public_file))
    socket.curve_publickey, socket.curve_secretkey = _key_pair(client_secret_file)
