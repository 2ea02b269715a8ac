"""The REQ/REP control socket: JSON requests, JSON replies, never a crash or a hang.

A request is a JSON object ``{"cmd": NAME, ...}``; the reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}``. Commands: ``status``, ``info``, ``record_start`` (``path``:
a JSONL capture of the raw stream), ``record_stop``, ``help``. See docs/protocol.md.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

Handler = Callable[[dict[str, Any]], dict[str, Any]]
MAX_REQUEST_BYTES = 64 * 1024


class RequestError(ValueError):
    """A request the daemon understood but cannot do; becomes ``{"ok": false}``."""


def handle(raw: bytes, handlers: dict[str, Handler]) -> bytes:
    """One request's bytes -> the reply's bytes. Every failure is an error reply."""
    try:
        if len(raw) > MAX_REQUEST_BYTES:
            raise RequestError(f"request larger than {MAX_REQUEST_BYTES} bytes")
        try:
            request = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RequestError(f"request is not UTF-8 JSON: {exc}") from None
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            raise RequestError('expected a JSON object like {"cmd": "status"}')
        cmd = request["cmd"]
        if cmd == "help":
            reply = {"commands": sorted([*handlers, "help"])}
        elif cmd not in handlers:
            raise RequestError(f"unknown cmd {cmd!r}; known: {', '.join(sorted([*handlers, 'help']))}")
        else:
            reply = handlers[cmd](request)
        return json.dumps({"ok": True, **reply}, allow_nan=False).encode()
    except (RequestError, ValueError, TypeError, OSError) as exc:
        return json.dumps({"ok": False, "error": str(exc)}).encode()
