"""Bus samples into the live view's publications, without the bus or the server (sans-IO).

:meth:`LiveFeed.sample` takes one bus sample (key and payload, as the recorder takes them) and returns what
to publish now; :meth:`LiveFeed.flush` returns what the wall clock (given, in ns) makes due. The channels are
the recorder's: the JSON twin of each good frame on ``/mav/<s>/<c>/<NAME>`` (schema and JSON from
:mod:`helisitl.protocol.jsonform`, the code the recorder's twins come from), each process log line as
``foxglove.Log``, and the 3-D scene (:mod:`.scene`) those frames move.

Time is simulated time. The clock is the newest ``time_unix_usec`` of the simulator's own SYSTEM_TIME (key
and frame ids ``<sysid>/SIM_COMPID``; a jump of more than :data:`MAX_CLOCK_STEP_NS` is refused, as the
recorder refuses it); nothing else moves it. A message is published at its own stamp when that lies within
the recorder's window around the clock (:data:`STAMP_AHEAD_NS`, :data:`STAMP_BEHIND_NS`), else at the clock,
and never before the last message of its topic.

Display rate, in wall-clock time: each periodic channel (the streams of :data:`PERIODIC_MESSAGES` and the
scene) is served at most ``rate_hz`` times a wall second (:data:`DISPLAY_RATE_HZ`, a screen's refresh; the
trail at most :data:`TRAIL_RATE_HZ`), its newest message each time: a frame that a newer one of its channel
replaces before the channel is due is never checked, decoded or encoded. Why wall time: the run's message
rate grows with its speed-up (at x12 the 250 Hz loop is ~3,000 frames a wall second per stream) and so did
the view's cost when it decimated in simulated time: at x12 a paper run's frames took 93 % of a core to serve
and 12.6 MB a wall second to each viewer (the trail, re-sent whole, 120 times), and three viewers took 27 % of
the flight's speed (x8.4 for x11.5). Bounded by the wall clock: 11 % of a core and 0.64 MB/s (~770 messages)
per viewer at x12, the same at any faster speed-up; what a viewer gives up is points:
at x12 a plot of a stream shows 5 points a simulated second (the log has every frame). ``rate_hz`` None
(``--live-rate all`` or ``0``) serves every message as it comes. Every other message (STATUSTEXT, the acks,
HEARTBEAT and its mode changes, parameters, mission traffic) is published as it comes, as the recorder keeps
a twin of each: an event is never decimated away. A held frame is checked when it is served: one that fails
is counted and its channel shows nothing until the next.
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
    message_id,
    split_frames,
)
from helisitl.protocol.jsonform import layouts

from .scene import SCENE_INPUTS, Scene, scene_publication
from .topics import FOXGLOVE_LOG_SCHEMA, SCENE_TRAIL, Publication, json_topic, log_topic

DISPLAY_RATE_HZ = 60.0  # messages a wall second per periodic channel: a screen's refresh
TRAIL_RATE_HZ = 4.0  # the trail's whole line (~600 poses) is re-sent each time: a few a second draw it
PERIODIC_MESSAGES = frozenset({
    "ODOMETRY", "HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH",  # every step
    "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD", "SYSTEM_TIME",  # telemetry streams
})  # fmt: skip
MAX_CLOCK_STEP_NS = 10_000_000_000  # the recorder's bounds (helisitl.logs.sink), the same clock rules
STAMP_AHEAD_NS = 1_000_000_000
STAMP_BEHIND_NS = 60_000_000_000
MAX_TOPICS = 1 << 14  # keys are any sender's choice: the bookkeeping stays bounded


@dataclasses.dataclass
class FeedStats:
    frames: int = 0  # frames seen (a periodic one is checked only when served)
    published: int = 0  # JSON messages returned (scene included)
    decimated: int = 0  # frames replaced by a newer one of their channel before it was due (display rate)
    bad: int = 0  # frames that failed the checks, and samples on keys of no known kind
    logs: int = 0


class _Topic:
    """One JSON channel: its name, whether it is periodic, and the last log time published on it."""

    __slots__ = ("last_ns", "layout", "name", "periodic", "source")

    def __init__(self, name: str, layout, source: tuple[int, int], periodic: bool):
        self.name, self.layout, self.source, self.periodic, self.last_ns = name, layout, source, periodic, 0


def display_period(rate_hz: float | None) -> int:
    """Wall ns between two messages of a periodic channel; 0 (every message) for None, 0 or infinity."""
    if rate_hz is None or rate_hz == 0 or rate_hz == float("inf"):
        return 0
    if not rate_hz > 0:
        raise ValueError(f"a display rate is a positive number of Hz (0 or 'all': every message), not {rate_hz!r}")
    return max(1, round(1e9 / rate_hz))


def parse_rate(text: str) -> float | None:
    """``--live-rate``: Hz, or ``all``/``0`` for every message (None); ValueError for anything else."""
    if str(text).strip().lower() == "all":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise ValueError(f"--live-rate is a number of Hz or 'all', not {text!r}") from None
    display_period(rate)
    return None if rate == 0 else rate


class LiveFeed:
    def __init__(self, rate_hz: float | None = DISPLAY_RATE_HZ, *, vehicle_sysid: int = 1, scene: Scene | None = None):
        self.period = display_period(rate_hz)
        self.trail_period = max(self.period, display_period(TRAIL_RATE_HZ)) if self.period else 0
        self.stats = FeedStats()
        self.counters = LinkCounters()
        self.scene = scene if scene is not None else Scene()
        self.clock_ns: int | None = None
        self._clock_key = (vehicle_sysid, SIM_COMPID)
        self._decoder = FrameDecoder(self.counters)
        self._layouts = layouts()
        self._topics: dict[tuple[int, int, int], _Topic] = {}  # (sysid, compid, msgid) -> its channel
        self._log_topics: dict[str, _Topic] = {}
        self._keys: dict[str, tuple] = {}  # bus key -> what it carries (its parse, made once)
        self._schemas: dict[int, dict] = {}  # msgid -> its JSON Schema, made once
        self._held: dict[_Topic, tuple[bytes, bool]] = {}  # periodic channel -> its newest frame, checked yet?
        self._held_scene: dict[str, tuple[dict | str, int]] = {}  # scene topic -> its newest (body, log ns)
        self._due_ns = self._trail_due_ns = 0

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

    def _topic(self, sysid: int, compid: int, msgid: int, layout) -> _Topic:
        key = (sysid, compid, msgid)
        topic = self._topics.get(key)
        if topic is None:
            name = json_topic(sysid, compid, layout.name)
            topic = _Topic(name, layout, (sysid, compid), layout.name in PERIODIC_MESSAGES)
            if len(self._topics) < MAX_TOPICS:
                self._topics[key] = topic
        return topic

    # -- samples ----------------------------------------------------------------------------
    def sample(self, key: str, payload: bytes) -> list[Publication]:
        """What one bus sample ``heli/<run>/<s>/<c>/mav/<NAME>`` or ``heli/<run>/log/<name>`` publishes now."""
        kind = self._keys.get(key)
        if kind is None:
            kind = _key_kind(key)
            if len(self._keys) < MAX_TOPICS:
                self._keys[key] = kind
        if kind[0] == "mav":
            out: list[Publication] = []
            for frame in _sample_frames(payload):
                self._frame(kind[1], kind[2], frame, out)
            return out
        if kind[0] == "log":
            return [self._log(kind[1], payload)]
        self.stats.bad += 1
        return []

    def _frame(self, sysid: int, compid: int, frame: bytes, out: list) -> None:
        self.stats.frames += 1
        layout = self._layouts.get(message_id(frame)) if len(frame) > HEADER_V2 else None
        if layout is None:  # short, or no id of the dialect: the full check says what is wrong with it
            msgid = self._decoder.validate(frame)
            if msgid is None:
                self.stats.bad += 1
            else:  # a good MAVLink 1 frame shorter than a MAVLink 2 header
                self._serve(self._topic(sysid, compid, msgid, self._layouts[msgid]), frame, out, checked=True)
            return
        topic = self._topic(sysid, compid, layout.msgid, layout)
        name = layout.name
        if (self.period and topic.periodic and name not in SCENE_INPUTS
                and not (name == "SYSTEM_TIME" and topic.source == self._clock_key)):  # fmt: skip
            if topic in self._held:
                self.stats.decimated += 1
            self._held[topic] = (frame, False)
            return
        if topic.periodic and self.period:  # the clock, or a scene input: looked at now, served when due
            stamp = layout.stamp(_payload(frame))
            checked = name == "SYSTEM_TIME" or self.scene.wants(name, topic.source, self._peek_time(topic, stamp))
            if checked:
                if self._decoder.validate(frame) is None:
                    self.stats.bad += 1
                    return
                if name == "SYSTEM_TIME":
                    self._clock(topic, stamp, frame)
                else:
                    self._to_scene(topic, frame, self._log_time(topic, stamp))
            if topic in self._held:
                self.stats.decimated += 1
            self._held[topic] = (frame, checked)
            return
        self._serve(topic, frame, out, checked=False)

    def _peek_time(self, topic: _Topic, stamp: int | None) -> int:
        last = topic.last_ns
        t = self._log_time(topic, stamp)
        topic.last_ns = last
        return t

    def _clock(self, topic: _Topic, stamp: int | None, frame: bytes) -> None:
        own_ids = (frame[5], frame[6]) if frame[0] == MAGIC_V2 else (frame[3], frame[4])
        if stamp is not None and own_ids == self._clock_key:
            self._move_clock(stamp)

    def _to_scene(self, topic: _Topic, frame: bytes, t: int) -> None:
        fields = topic.layout.to_dict(topic.layout.unpack(_payload(frame)))
        for scene_topic, body in self.scene.update(topic.layout.name, topic.source, fields, t):
            self._held_scene[scene_topic] = (body, t)

    def _serve(self, topic: _Topic, frame: bytes, out: list, *, checked: bool) -> None:
        """The JSON twin of ``frame`` (and, unheld, the scene it moves) into ``out``."""
        if not checked and self._decoder.validate(frame) is None:
            self.stats.bad += 1
            return
        layout = topic.layout
        payload = _payload(frame)
        stamp = layout.stamp(payload)
        if layout.name == "SYSTEM_TIME" and topic.source == self._clock_key:
            self._clock(topic, stamp, frame)
        t = self._log_time(topic, stamp)
        items = layout.unpack(payload)
        schema = self._schemas.get(layout.msgid) or self._schemas.setdefault(layout.msgid, layout.json_schema())
        out.append(Publication(topic.name, f"mavlink.{layout.name}", schema, layout.to_json(items), t))
        made = 1
        if layout.name in SCENE_INPUTS and not (self.period and topic.periodic):
            scene = self.scene.update(layout.name, topic.source, layout.to_dict(items), t)
            out += [scene_publication(scene_topic, body, t) for scene_topic, body in scene]
            made += len(scene)
        self.stats.published += made

    # -- the wall clock ---------------------------------------------------------------------
    def due(self, now_ns: int) -> bool:
        """Whether the periodic channels are due at wall time ``now_ns`` (always, serving every message)."""
        return not self.period or now_ns >= self._due_ns

    def flush(self, now_ns: int) -> list[Publication]:
        """The newest held message of each periodic channel, when they are due at wall time ``now_ns``."""
        if not self.period or now_ns < self._due_ns:
            return []
        self._due_ns = now_ns + self.period
        out: list[Publication] = []
        held, self._held = self._held, {}
        for topic, (frame, checked) in held.items():
            self._serve(topic, frame, out, checked=checked)
        trail_due = now_ns >= self._trail_due_ns
        for scene_topic, (body, t) in list(self._held_scene.items()):
            if scene_topic == SCENE_TRAIL and not trail_due:
                continue
            out.append(scene_publication(scene_topic, body, t))
            self.stats.published += 1
            del self._held_scene[scene_topic]
        if trail_due:
            self._trail_due_ns = now_ns + self.trail_period
        return out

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
        topic = self._log_topics.get(name)
        if topic is None:
            topic = _Topic(name, None, (0, 0), False)
            if len(self._log_topics) < MAX_TOPICS:
                self._log_topics[name] = topic
        t = self._log_time(topic, stamp)
        entry = {"timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                 "level": _small_int(record.get("level", 2)), "message": str(record.get("message", "")),
                 "name": str(record.get("name", "")), "file": str(record.get("file", "")),
                 "line": _small_int(record.get("line", 0))}  # fmt: skip
        self.stats.logs += 1
        self.stats.published += 1
        return Publication(name, "foxglove.Log", FOXGLOVE_LOG_SCHEMA, json.dumps(entry), t)


def _key_kind(key: str) -> tuple:
    """("mav", sysid, compid) for ``heli/<run>/<s>/<c>/mav/<NAME>``, ("log", name) for ``heli/<run>/log/<name>``,
    ("bad",) for anything else."""
    parts = key.split("/")
    if len(parts) == 6 and parts[4] == "mav" and parts[2].isdigit() and parts[3].isdigit():
        return ("mav", int(parts[2]), int(parts[3]))
    if len(parts) == 4 and parts[2] == "log":
        return ("log", parts[3])
    return ("bad",)


def _payload(frame: bytes) -> bytes:
    header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
    return frame[header : header + frame[1]]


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
