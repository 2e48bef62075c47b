"""What the autopilot's sans-IO services hand back to the process: messages to send and status texts.

A service (:mod:`autopilot.mission`, :mod:`autopilot.telemetry`, :mod:`autopilot.parameters`,
:mod:`autopilot.reference_service`, :mod:`autopilot.failsafes`, :mod:`autopilot.commands`) takes
decoded messages and the simulated time and returns these; only the process touches the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

from helisitl.protocol import dialect
from helisitl.protocol.constants import SEVERITY_INFO

from .mission import Reply

__all__ = ["Reply", "Status", "reply"]

_fieldnames: dict[str, list[str]] = {}


@dataclass(frozen=True)
class Status:
    """A STATUSTEXT (and log line) to send."""

    text: str
    severity: int = SEVERITY_INFO


def reply(name: str, *args) -> Reply:
    """A :class:`Reply` from the encoder's positional arguments (the message's field order)."""
    if not _fieldnames:
        _fieldnames.update({n: cls.fieldnames for n, cls in dialect.message_classes().items()})
    return Reply(name, dict(zip(_fieldnames[name], args, strict=False)))
