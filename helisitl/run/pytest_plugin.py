"""Alias: the pytest plugin's old path; the plugin lives in :mod:`helisitl.testing.plugin` now.

Kept for an installation whose ``pytest11`` entry point still names this module, and for
``-p helisitl.run.pytest_plugin`` or ``pytest_plugins = [...]``.

It is a loader, not a copy: it registers the plugin module itself, and only when pytest does not hold it
already (under the entry point's name or its own), so the fixtures and options are never registered twice.
Its other names (``resolve``, ``InProcess``, ...) are looked up in the plugin when asked for, so that pytest,
which registers every hook and fixture it finds in a plugin module's namespace, finds none here. It belongs
to the testing layer (tests/test_layering.py): nothing in the run imports it.
"""

from __future__ import annotations

import importlib

PLUGIN = "helisitl.testing.plugin"


def pytest_addhooks(pluginmanager):
    plugin = importlib.import_module(PLUGIN)
    if not pluginmanager.is_registered(plugin):
        pluginmanager.register(plugin, PLUGIN)


def __getattr__(name: str):
    if name.startswith("pytest_"):  # a hook asked for by name is this loader's own, or none
        raise AttributeError(name)
    return getattr(importlib.import_module(PLUGIN), name)
