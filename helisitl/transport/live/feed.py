"""Bus samples into the live view's publications, without the bus or the server (sans-IO).

:meth:`LiveFeed.sample` takes one bus sample (key and payload, as the recorder takes them) and returns what
to publish: the JSON twin of each good frame on the recorder's channel (``/mav/<s>/<c>/<NAME>``, schema and
JSON from :mod:`helisitl.protocol.jsonform`, the code the recorder's twins come from), each process log line
as ``foxglove.Log``, and the 3-D scene (:mod:`.scene`) those frames move.

Time is simulated time. The clock is the newest ``time_unix_usec`` of the simulator's own SYSTEM_TIME (key
and frame ids ``<sysid>/SIM_COMPID``; a jump of more than :data:`MAX_CLOCK_STEP_NS` is refused, as the
recorder refuses it); nothing else moves it. A message is published at its own stamp when that lies within
the recorder's window around the clock (:data:`STAMP_AHEAD_NS`, :data:`STAMP_BEHIND_NS`), else at the clock,
and never before the last message of its topic.

Display decimation: the periodic streams (:data:`DECIMATED_MESSAGES`) get the first message of each
``1/rate_hz`` slot of simulated time per topic (:data:`DISPLAY_RATE_HZ` by default); every other message
(STATUSTEXT, the acks, HEARTBEAT and its mode changes, parameters, mission traffic) is published every time,
as the recorder keeps a twin of each: an event is never decimated away.
"""

from __future__ import annotations

import dataclasses
import json

from helisitl.protocol.constants import SIM_COMPID
from helisitl.protocol.frames import (
    HEADER_V1,
    HEADER_V2,
    MAGIC_V2,
    FrameDecoder,
    LinkCounters,
    frame_length,
    split_frames,
)
from helisitl.protocol.jsonform import layouts

from .scene import SCENE_INPUTS, Scene
from .topics import FOXGLOVE_LOG_SCHEMA, Publication, json_topic, log_topic

DISPLAY_RATE_HZ = 25.0  # a plot of the loop's signals needs no more; the log keeps every frame
DECIMATED_MESSAGES = frozenset({
    "ODOMETRY", "HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH",  # every step
    "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD", "SYSTEM_TIME",  # telemetry streams
})  # fmt: skip
MAX_CLOCK_STEP_NS = 10_000_000_000  # the recorder's bounds (helisitl.logs.sink), the same clock rules
STAMP_AHEAD_NS = 1_000_000_000
STAMP_BEHIND_NS = 60_000_000_000
MAX_TOPICS = 1 << 14  # keys are any sender's choice: the bookkeeping stays bounded


@dataclasses.dataclass
class FeedStats:
    frames: int = 0  # good frames seen
    published: int = 0  # JSON messages returned (scene included)
    decimated: int = 0  # good frames not published (display rate)
    bad: int = 0  # frames that failed the checks, and samples on keys of no known kind
    logs: int = 0


class _Topic:
    __slots__ = ("last_ns", "period", "slot")

    def __init__(self, period: int):
        self.period, self.slot, self.last_ns = period, -1, 0

    def due(self, t: int) -> bool:
        if not self.period:
            return True
        slot = t // self.period
        if slot == self.slot:
            return False
        self.slot = slot
        return True


def display_period(rate_hz: float | None) -> int:
    """ns between two published messages of a decimated topic; 0 (every message) for None or infinity."""
    if rate_hz is None or rate_hz == float("inf"):
        return 0
    if not rate_hz > 0:
        raise ValueError(f"a display rate is a positive number of Hz, not {rate_hz!r}")
    return max(1, round(1e9 / rate_hz))


class LiveFeed:
    def __init__(self, rate_hz: float | None = DISPLAY_RATE_HZ, *, vehicle_sysid: int = 1, scene: Scene | None = None):
        self.period = display_period(rate_hz)
        self.stats = FeedStats()
        self.counters = LinkCounters()
        self.scene = scene if scene is not None else Scene()
        self.clock_ns: int | None = None
        self._clock_key = (vehicle_sysid, SIM_COMPID)
        self._decoder = FrameDecoder(self.counters)
        self._layouts = layouts()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[int, dict] = {}  # msgid -> its JSON Schema, made once

    # -- time -------------------------------------------------------------------------------
    def _move_clock(self, stamp: int) -> None:
        clock = self.clock_ns
        if clock is None or clock < stamp <= clock + MAX_CLOCK_STEP_NS:
            self.clock_ns = stamp

    def _log_time(self, topic: _Topic, stamp: int | None) -> int:
        clock = self.clock_ns
        if clock is None:
            t = stamp or 0
        elif stamp is not None and -STAMP_BEHIND_NS <= stamp - clock <= STAMP_AHEAD_NS:
            t = stamp
        else:
            t = clock
        t = max(t, topic.last_ns)
        topic.last_ns = t
        return t

    def _topic(self, name: str, decimated: bool) -> _Topic:
        topic = self._topics.get(name)
        if topic is None:
            topic = _Topic(self.period if decimated else 0)
            if len(self._topics) < MAX_TOPICS:
                self._topics[name] = topic
        return topic

    # -- samples ----------------------------------------------------------------------------
    def sample(self, key: str, payload: bytes) -> list[Publication]:
        """What one bus sample ``heli/<run>/<s>/<c>/mav/<NAME>`` or ``heli/<run>/log/<name>`` publishes."""
        parts = key.split("/")
        if len(parts) == 6 and parts[4] == "mav" and parts[2].isdigit() and parts[3].isdigit():
            out: list[Publication] = []
            for frame in _sample_frames(payload):
                self._frame(int(parts[2]), int(parts[3]), frame, out)
            return out
        if len(parts) == 4 and parts[2] == "log":
            return [self._log(parts[3], payload)]
        self.stats.bad += 1
        return []

    def _frame(self, sysid: int, compid: int, frame: bytes, out: list) -> None:
        msgid = self._decoder.validate(frame)
        if msgid is None:
            self.stats.bad += 1
            return
        self.stats.frames += 1
        layout = self._layouts[msgid]
        header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
        payload = frame[header : header + frame[1]]
        stamp = layout.stamp(payload)
        own_ids = (frame[5], frame[6]) if frame[0] == MAGIC_V2 else (frame[3], frame[4])
        if layout.name == "SYSTEM_TIME" and stamp is not None and (sysid, compid) == own_ids == self._clock_key:
            self._move_clock(stamp)
        name = json_topic(sysid, compid, layout.name)
        topic = self._topic(name, layout.name in DECIMATED_MESSAGES)
        t = self._log_time(topic, stamp)
        wanted = layout.name in SCENE_INPUTS
        due = topic.due(t)
        if not (due or wanted):
            self.stats.decimated += 1
            return
        items = layout.unpack(payload)
        made = []
        if due:
            schema = self._schemas.get(msgid) or self._schemas.setdefault(msgid, layout.json_schema())
            made.append(Publication(name, f"mavlink.{layout.name}", schema, layout.to_json(items), t))
        else:
            self.stats.decimated += 1
        if wanted:
            made += self.scene.note(layout.name, (sysid, compid), layout.to_dict(items), t)
        self.stats.published += len(made)
        out += made

    def _log(self, process: str, payload: bytes) -> Publication:
        try:
            record = json.loads(payload)
            if not isinstance(record, dict):
                raise ValueError
        except Exception:  # noqa: BLE001 - not a JSON object: keep the text, as the recorder does
            record = {"message": bytes(payload).decode("utf-8", errors="replace")}
        stamp = record.get("time_usec")
        stamp = stamp * 1000 if isinstance(stamp, int) and not isinstance(stamp, bool) and stamp >= 0 else None
        name = log_topic(process)
        t = self._log_time(self._topic(name, False), stamp)
        entry = {"timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                 "level": _small_int(record.get("level", 2)), "message": str(record.get("message", "")),
                 "name": str(record.get("name", "")), "file": str(record.get("file", "")),
                 "line": _small_int(record.get("line", 0))}  # fmt: skip
        self.stats.logs += 1
        self.stats.published += 1
        return Publication(name, "foxglove.Log", FOXGLOVE_LOG_SCHEMA, json.dumps(entry), t)


def _small_int(value) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 1 << 31 else 0


def _sample_frames(payload) -> list:
    """One frame, or a batch of whole frames back to back; a sample not ending on a whole frame is one bad
    frame (the recorder's rule: junk after a good frame must not pass for its sender's)."""
    n = frame_length(payload)
    if n is None or n >= len(payload):
        return [payload]
    frames = split_frames(payload)
    return frames if frame_length(frames[-1]) == len(frames[-1]) else [payload]
