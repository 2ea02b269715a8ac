"""``jsonl``: every message as one JSON object per line, flushed per message (a kill loses nothing).

Each line is the message's payload with its ``"topic"`` added, the format of
:mod:`mocapfilter.replay.capture`, so a file of ``angles.raw`` lines replays with ``mocapfilter replay``.
Options: ``path`` (default ``mocapfilter.jsonl``; appended to), ``topics`` (comma-separated topic
prefixes, default all four).
"""

from __future__ import annotations

from typing import Any

from mocapfilter.daemon.plugins.base import Plugin, topics_option
from mocapfilter.daemon.protocol import TOPICS
from mocapfilter.replay.capture import CaptureWriter


class JsonlPlugin(Plugin):
    name = "jsonl"

    def __init__(self, path: str = "mocapfilter.jsonl", topics: Any = None, **options: Any) -> None:
        super().__init__(**options)
        self.topics = topics_option(topics, TOPICS)
        self._writer = CaptureWriter(path)
        self.path = self._writer.path

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic.startswith(self.topics):  # the listener may subscribe to more for other plugins
            self._writer.write_payload({"topic": topic, **payload})

    def close(self) -> None:
        self._writer.close()
