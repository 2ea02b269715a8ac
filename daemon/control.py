"""The control socket's requests: JSON in, JSON out, never a crash, a hang or a deep parse.

A request is a JSON object ``{"cmd": NAME, ...}``; the reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}``. Commands: ``status``, ``info``, ``start``, ``record_start``
(``path``: a file name in the recordings folder), ``record_stop``, ``help``. See docs/protocol.md.
Limits are checked on the bytes before anything is parsed: at most :data:`MAX_REQUEST_BYTES`, and
at most :data:`MAX_BRACKETS` ``[``/``{`` in all (a request is a flat object, so JSON nested
thousands deep never reaches the parser's recursion).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

Handler = Callable[[dict[str, Any]], dict[str, Any]]
MAX_REQUEST_BYTES = 64 * 1024
MAX_BRACKETS = 32

log = logging.getLogger(__name__)


class RequestError(ValueError):
    """A request the daemon understood but cannot do; becomes ``{"ok": false}``."""


def split_request(frames: list[bytes]) -> tuple[list[bytes], bytes]:
    """A ROUTER message -> (the envelope to send the reply back with, the request's bytes).

    A REQ client's message is ``[identity, b"", request]``; a DEALER's may leave out the empty
    delimiter. Anything else gets an error reply for its one request (the body is then ``b""``).
    """
    cut = frames.index(b"", 1) + 1 if b"" in frames[1:] else 1
    envelope, body = frames[:cut], frames[cut:]
    return envelope, body[0] if len(body) == 1 else b""


def handle(raw: bytes, handlers: dict[str, Handler]) -> bytes:
    """One request's bytes -> the reply's bytes. Every failure is an error reply."""
    try:
        return json.dumps({"ok": True, **_answer(raw, handlers)}, allow_nan=False).encode()
    except (ValueError, TypeError, OSError) as exc:  # RequestError, a bad value, a file
        return json.dumps({"ok": False, "error": str(exc)}).encode()
    except Exception as exc:  # a bug must not take the daemon down: said, logged, served on
        log.exception("control request failed")
        return json.dumps({"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}
                          ).encode()


def _answer(raw: bytes, handlers: dict[str, Handler]) -> dict[str, Any]:
    if not raw:
        raise RequestError("expected one frame holding a JSON object like {\"cmd\": \"status\"}")
    if len(raw) > MAX_REQUEST_BYTES:
        raise RequestError(f"request larger than {MAX_REQUEST_BYTES} bytes")
    if raw.count(b"[") + raw.count(b"{") > MAX_BRACKETS:
        raise RequestError(f"request has more than {MAX_BRACKETS} brackets: a request is one "
                           "flat JSON object")
    try:
        request = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(f"request is not UTF-8 JSON: {exc}") from None
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        raise RequestError('expected a JSON object like {"cmd": "status"}')
    cmd = request["cmd"]
    if cmd == "help":
        return {"commands": sorted([*handlers, "help"])}
    if cmd not in handlers:
        raise RequestError(f"unknown cmd {cmd!r}; known: {', '.join(sorted([*handlers, 'help']))}")
    return handlers[cmd](request)
