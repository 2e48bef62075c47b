"""Publisher hooks: a callable ``hook(publisher, key, proc) -> publisher`` that every publisher a
:class:`~helisitl.transport.bus.Bus` declares goes through (once, at declaration: never per sample), so
that test machinery such as the fault injector can stand between a process and the wire without the
transport knowing it.

What installs a hook is named, never imported by the transport: ``HELI_BUS_PUBLISHER_HOOK=module:fn``
(several separated by commas) names installers, each called once per process with no argument and
returning the hook; ``HELI_BUS_FAULTS`` (the fault injector's spec) implies :data:`FAULTS_INSTALLER`.
The environment is read at each declaration, so a spec set after import (a test's ``monkeypatch``)
applies to the publishers declared after it. Code may also :func:`add_publisher_hook` directly.
An installer that does not load is reported once on the log and left out: the process goes on.
"""

import importlib
import logging
import os
import threading

HOOK_ENV = "HELI_BUS_PUBLISHER_HOOK"
FAULTS_ENV = "HELI_BUS_FAULTS"
FAULTS_INSTALLER = "helisitl.testing.faults:install"

log = logging.getLogger(__name__)
_hooks: list = []
_installed: dict[str, object] = {}  # installer name -> its hook (None: it did not load)
_lock = threading.Lock()


def add_publisher_hook(hook) -> None:
    with _lock:
        if hook not in _hooks:
            _hooks.append(hook)


def remove_publisher_hook(hook) -> None:
    with _lock:
        if hook in _hooks:
            _hooks.remove(hook)


def installers_from_env(environ=os.environ) -> list[str]:
    """The installers the environment names, in order (``HELI_BUS_FAULTS`` implies the fault injector's)."""
    names = [n.strip() for n in environ.get(HOOK_ENV, "").split(",") if n.strip()]
    if environ.get(FAULTS_ENV, "").strip() and FAULTS_INSTALLER not in names:
        names.append(FAULTS_INSTALLER)
    return names


def _load(name: str):
    """The hook the installer ``module:fn`` returns, or None (reported) when it does not load."""
    module, sep, attr = name.partition(":")
    try:
        if not sep or not module or not attr:
            raise ValueError("expected module:function")
        return getattr(importlib.import_module(module), attr)()
    except Exception as exc:  # noqa: BLE001 - a misnamed hook must not end the process
        log.error("publisher hook %r not installed: %s", name, exc)
        return None


def wrap(publisher, key: str, proc: str):
    """``publisher`` through every hook installed (those the environment names installed now)."""
    for name in installers_from_env():
        if name not in _installed:
            with _lock:
                if name not in _installed:
                    _installed[name] = hook = _load(name)
                    if hook is not None and hook not in _hooks:
                        _hooks.append(hook)
    for hook in tuple(_hooks):
        publisher = hook(publisher, key, proc)
    return publisher
