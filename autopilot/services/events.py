"""What the autopilot's sans-IO services hand back to the process, in the order it must act on them.

A service takes a decoded message and the simulated time and returns an output: a list of effects, each
one of :class:`Reply` (a message to send), :class:`Status` (a STATUSTEXT and log line), :class:`Refusal`
(why a command was refused: said once per quiet period, since a flood of refused commands must not become a
flood of STATUSTEXT) or :data:`HEARTBEAT_NOW` (the mode, the armed state or a failsafe changed: the
HEARTBEAT goes out at once, not at its next beat). One shape for every service, so the process acts on all
of them the same way; only the process touches the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

from helisitl.protocol import dialect
from helisitl.protocol.constants import SEVERITY_INFO, SEVERITY_WARNING, STATUSTEXT_LEN

from .mission import Reply

__all__ = [
    "QuietRefusals",
    "HEARTBEAT_NOW",
    "Refusal",
    "Refusals",
    "Reply",
    "Status",
    "replies",
    "reply",
    "statuses",
    "statustext_chunks",
]

MAX_TEXT_CHUNKS = 8  # a longer text is cut there (our texts are a line or two)

_fieldnames: dict[str, list[str]] = {}


@dataclass(frozen=True)
class Status:
    """A STATUSTEXT (and log line) to send."""

    text: str
    severity: int = SEVERITY_INFO


@dataclass(frozen=True)
class Refusal:
    """Why a command was refused (its MAV_RESULT went in the ack): a warning said at most once a quiet period."""

    text: str


@dataclass(frozen=True)
class HeartbeatNow:
    """The HEARTBEAT goes out now: what it says (mode, armed, failsafes) may have changed."""


HEARTBEAT_NOW = HeartbeatNow()


def replies(output) -> list[Reply]:
    """The messages an output sends, in order."""
    return [e for e in output if isinstance(e, Reply)]


def statuses(output) -> list[Status]:
    """The status texts an output says, in order."""
    return [e for e in output if isinstance(e, Status)]


def reply(name: str, *args) -> Reply:
    """A :class:`Reply` from the encoder's positional arguments (the message's field order)."""
    if not _fieldnames:
        _fieldnames.update({n: cls.fieldnames for n, cls in dialect.message_classes().items()})
    return Reply(name, dict(zip(_fieldnames[name], args, strict=False)))


def statustext_chunks(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """(text bytes, id, chunk_seq) of the STATUSTEXT frames that carry ``text`` (MAVLink 2): one frame
    with id 0 when it fits, else ``STATUSTEXT_LEN``-byte chunks under ``chunk_id`` (nonzero). A null
    on the wire ends the text, so a text that fills its last chunk gets an empty chunk after it."""
    data = text.encode()
    if len(data) <= STATUSTEXT_LEN:
        return [(data, 0, 0)]
    data = data[: STATUSTEXT_LEN * MAX_TEXT_CHUNKS - 1]  # a cut text still ends in a short chunk
    chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [(chunk, chunk_id, seq) for seq, chunk in enumerate(chunks)]


class Refusals:
    """Frames dropped because of who sent them, counted per kind; the first of each (kind, sender)
    is reported (a flood from one sender is one line, not a line per frame)."""

    MAX_REPORTED = 64  # (kind, sender) pairs remembered; beyond that they are only counted

    def __init__(self):
        self.counts: dict[str, int] = {}
        self._reported: set[tuple[str, tuple[int, int]]] = set()

    def refuse(self, kind: str, sender: tuple[int, int], why: str) -> list[Status]:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        key = (kind, sender)
        if key in self._reported or len(self._reported) >= self.MAX_REPORTED:
            return []
        self._reported.add(key)
        return [Status(f"ignoring {kind} from {sender[0]}/{sender[1]}: {why}", SEVERITY_WARNING)]


class QuietRefusals:
    """Which refusals to say: each text at most once per ``quiet_s`` of wall time. Each refused command is
    answered with its MAV_RESULT, but a flood of them must not become a flood of STATUSTEXT."""

    MAX_REMEMBERED = 256  # texts remembered; beyond that the memory starts again

    def __init__(self, quiet_s: float):
        self.quiet_s = quiet_s
        self._said: dict[str, float] = {}  # text -> wall time it was last said
        self.unsaid = 0  # refusals not said again within the quiet period

    def say(self, text: str, wall_s: float) -> bool:
        if wall_s - self._said.get(text, -self.quiet_s) < self.quiet_s:
            self.unsaid += 1
            return False
        if len(self._said) > self.MAX_REMEMBERED:
            self._said.clear()
        self._said[text] = wall_s
        return True
