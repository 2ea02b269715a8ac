"""Subscriber plugins and their registry: built-ins, installed packages, and ``module:Class``.

:func:`load_plugin` finds a plugin by name among the built-ins, then among the entry points of the
group ``mocapfilter.plugins`` that installed packages declare (value ``"pkg.module:ClassName"``),
and also takes ``"module:ClassName"`` for a plugin that is importable but not installed (a local
file on ``PYTHONPATH``). See docs/plugins.md.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points
from typing import Any

from mocapfilter.daemon.plugins.base import CleanTake, Plugin, PluginError, parse_options

__all__ = ["ENTRY_POINT_GROUP", "CleanTake", "Plugin", "PluginError", "available_plugins",
           "load_plugin", "parse_options"]

ENTRY_POINT_GROUP = "mocapfilter.plugins"
BUILTINS = {
    "print": "mocapfilter.daemon.plugins.printer:PrintPlugin",
    "jsonl": "mocapfilter.daemon.plugins.jsonl:JsonlPlugin",
    "csv": "mocapfilter.daemon.plugins.csvfile:CsvPlugin",
    "amc": "mocapfilter.daemon.plugins.amc:AmcPlugin",
    "bvh": "mocapfilter.daemon.plugins.bvh:BvhPlugin",
    "osc": "mocapfilter.daemon.plugins.osc:OscPlugin",
    "lsl": "mocapfilter.daemon.plugins.lsl:LslPlugin",
    "foxglove": "mocapfilter.daemon.plugins.foxglove:FoxglovePlugin",
    "plot": "mocapfilter.daemon.plugins.plot:PlotPlugin",
}

log = logging.getLogger(__name__)


def available_plugins() -> dict[str, str]:
    """Plugin name -> ``"module:Class"``, built-ins first; a built-in name cannot be taken over."""
    found = dict(BUILTINS)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in BUILTINS:
            log.warning("ignoring the %s plugin of %s: a built-in has that name", ep.name, ep.value)
        else:
            found.setdefault(ep.name, ep.value)
    return dict(sorted(found.items()))


def _import(target: str) -> type:
    module_name, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except ImportError as exc:
        raise PluginError(f"cannot import plugin {target!r}: {exc}") from exc
    except AttributeError:
        raise PluginError(f"module {module_name!r} has no {attr!r} (plugin {target!r})") from None
    if not isinstance(obj, type) or not all(callable(getattr(obj, m, None))
                                            for m in ("start", "handle", "close")):
        raise PluginError(f"{target!r} is not a plugin class (start, handle and close methods)")
    return obj


def load_plugin(name: str, **options: Any) -> Plugin:
    """Build the plugin called ``name`` (or given as ``"module:Class"``) with ``options``."""
    if ":" in name:
        target = name
    else:
        known = available_plugins()
        if name not in known:
            raise PluginError(f"unknown plugin {name!r}; known plugins: {', '.join(known)} "
                              f"(or give one as module:Class)")
        target = known[name]
    cls = _import(target)
    plugin = cls(**options)
    if not getattr(plugin, "name", ""):
        plugin.name = name
    return plugin
