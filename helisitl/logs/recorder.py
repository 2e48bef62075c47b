"""The run recorder: everything that crosses a run's bus, into one MCAP file.

Channels (``<s>/<c>`` is the source system/component from the bus key):

- ``/raw/<s>/<c>/<NAME>``: every good frame as it was on the wire, schemaless,
  message encoding ``mavlink2`` (replay it, or decode it with pymavlink);
- ``/mav/<s>/<c>/<NAME>``: the same message as JSON (decimated, below), schema ``mavlink.<NAME>``
  (JSON Schema generated from the dialect in the subset Foxglove and Lichtblick both read: arrays as
  arrays, one type per field, NaN moved aside; :mod:`helisitl.protocol.jsonform`);
- ``/log/<process>``: the processes' log lines, as ``foxglove.Log``;
- ``/bad/<s>/<c>/<NAME>``: frames that failed the receive checks, raw, for debugging;
- metadata ``heli-sitl.run`` (whatever the starter passes: scenario, seed, git revision,
  package versions) and, when the file is finished, ``heli-sitl.recorder`` (counts).

One channel per source and name rather than per name: the autopilot and a ground
station both send HEARTBEAT, and a plot should not mix them.

``log_time`` is simulated time, from the simulator's clock only (ARCHITECTURE.md, Logs):

- the clock is the newest own time stamp (:attr:`Layout.stamp_field`: ``time_usec``,
  ``time_unix_usec`` of SYSTEM_TIME, ``time_boot_ms``) of a frame from the simulator (component
  :data:`CLOCK_COMPID` on the bus key); a frame of any other source never moves it, and neither
  can a simulator frame that jumps more than :data:`MAX_CLOCK_STEP_NS` ahead (the first one excepted);
- a message with its own stamp is logged at that stamp when it lies at most
  :data:`STAMP_AHEAD_NS` ahead of the clock or :data:`STAMP_BEHIND_NS` behind it. Behind is
  wide because another source's frames come over another link: the autopilot's command or
  ATTITUDE reaches a recorder that has fallen behind (a loaded machine, CI) well after the
  simulator's newer frames, 1.4 s late was seen. Otherwise, and for a message without a stamp,
  at the clock when it arrived (``stamps_ignored`` counts those);
- log time never goes backwards on a channel: a stamp below the channel's last log time is
  logged at that time (``stamps_behind``). A UDP client's ``time_usec`` of 2^64 - 1 is an ignored
  stamp, never a log time that the MCAP writer cannot pack.

``publish_time`` is the wall clock at reception (ns since the epoch), so wall-clock pacing can be
read back too.

Cost (bench/bench_recorder.py replays a run's frames through :class:`McapSink`): raw frames go in at
the full rate with little per-frame work (check, read the stamp, one record). The JSON twins for
viewers cost most (unpack, format, a second record, half the bytes), so they are decimated per
channel: the per-step messages (:data:`PER_STEP_MESSAGES`) at :data:`JSON_RATE_HZ` (what a plot of a
1 kHz step needs), on the same simulated-time grid for every channel (the first message of each
1/rate-second slot); every other message (telemetry, acks, STATUSTEXT) keeps a twin per frame. Both
are configurable per message name; ``heli-log json`` rewrites a log with the JSON at any rate from
its raw channels. ``heli-log metrics`` reads only the raw channels. Measured on the paper run's
frames: ~9 us of CPU per frame with the default twins, ~7 us raw only, ~30 us with a twin of every
frame (main's recorder: 32 us); the log 111 MB, 99 MB raw only, 260 MB with every twin. Live, zenoh's
threads delivering the samples to this process cost several times the writing (~45 us a sample here).

Loss (issue 12: nothing lost silently). Publishers drop rather than wait for a recorder that
falls behind (:mod:`helisitl.transport.bus`), so the recorder counts what it missed from the
MAVLink sequence number of each source (``<sysid>/<compid>`` of the bus key; one encoder per
process): a jump of the 8-bit number by n > 1 is n - 1 frames lost, and a frame that arrives
late (a number just behind the last) takes one back. The count is a lower bound (a gap of a
multiple of 256 frames reads as none; ``loss_events`` counts the jumps). Frames the bridge relays
from UDP are not counted (that link loses frames of its own). ``lost`` in the finished file's
``heli-sitl.recorder`` metadata sums the vehicle's sources (system :data:`VEHICLE_SYSID`),
``lost.<s>/<c>`` gives each source. Exact for the lockstep: given the run's control period (metadata
``dt``, as the launcher passes it), ``lost_steps`` counts the simulator's ODOMETRY control frames missing
between the first and the last one recorded (a re-sent state counts once). The launcher fails a run
whose recorder lost frames or steps.

Durability: the writer is flushed at least once per wall second, so a SIGKILL loses at
most about a second; :func:`recover` rewrites such a file with a valid index and footer.
SIGINT/SIGTERM finish the file properly.

Why the ``mcap`` package and not foxglove-sdk (measured here on 2 cores; see
bench/bench_bus.py, section 4). Writing the two records of one frame (raw + JSON) costs
9-13 us of CPU with mcap and 2.5-4 us with foxglove-sdk. But the whole recorder, receiving from zenoh,
checking, converting to JSON (the precomputed layouts of :mod:`helisitl.protocol.jsonform`)
and writing, costs ~55 us of CPU per frame at 15k frames/s, and keeps up with 5 frames
per step at 3000 steps/s using ~50-70% of one core with mcap; foxglove-sdk would save
8-15% of a core of that. For it we would add a 19 MB dependency with a global
context and its own compression threads (competing with the simulator for the two
cores), lose true schemaless channels (it writes an empty schema record instead of
schema id 0) and the choice of ``publish_time``. mcap is already a dependency and pure
Python: it wins. Message indexes are kept (~5 us and ~32 bytes per message) because
C++ readers such as PlotJuggler's need them to read in time order.
"""

import dataclasses
import itertools
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from importlib import metadata as importlib_metadata
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from helisitl.protocol.frames import (
    HEADER_V1,
    HEADER_V2,
    MAGIC_V1,
    MAGIC_V2,
    FrameDecoder,
    LinkCounters,
    frame_length,
    split_frames,
)
from helisitl.protocol.jsonform import layouts
from helisitl.transport.bus import Bus, BusConfig, FrameSubscription, run_key

RAW_ENCODING = "mavlink2"
RUN_METADATA = "heli-sitl.run"
RECORDER_METADATA = "heli-sitl.recorder"
LOG_DIR = Path("logs")
FLUSH_INTERVAL_S = 1.0
# zstd at mcap's level with 1 MiB chunks: bench/bench_recorder.py measured lz4 23 % larger, higher
# zstd levels or 4 MiB chunks < 1.5 % smaller for 2-4x the compression time.
CHUNK_SIZE = 1 << 20
COMPRESSION = CompressionType.ZSTD
CLOCK_COMPID = 220  # the simulator's component id (simulator/process.py SIM_COMPID): the run's clock
STAMP_AHEAD_NS = 1_000_000_000  # own stamps at most this far ahead of the clock are log times
STAMP_BEHIND_NS = 60_000_000_000  # ... and at most this far behind it (late delivery, module doc)
MAX_CLOCK_STEP_NS = 10_000_000_000  # the simulator's clock moves ~1 ms a frame; a bigger jump is refused
# JSON twins of the messages sent every step: what a plot of a 1 kHz step needs; the others (telemetry at
# <= 50 Hz, acks, STATUSTEXT, mission traffic) keep a twin per frame: an event must never be decimated away
PER_STEP_MESSAGES = ("ODOMETRY", "HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH")
JSON_RATE_HZ = 50.0
DEFAULT_JSON_RATES = dict.fromkeys(PER_STEP_MESSAGES, JSON_RATE_HZ)
LINGER_S, LINGER_MAX_S = 0.2, 2.0
INBOX_CAPACITY = 1 << 16  # ~4 s of the lockstep mix at 3000 steps/s: room while a chunk compresses
# Message indexes cost ~5 us and ~32 bytes per message, but C++ readers (PlotJuggler,
# mcap::IndexedMessageReader) need them to read in time order: keep them.
WRITER_INDEXES = IndexType.ALL
VEHICLE_SYSID = 1  # the vehicle's system id: its sources' loss is ``lost`` (module doc)
REORDER_WINDOW = 120  # a sender's frame this many numbers behind its newest may still come (SequenceGaps)

log = logging.getLogger(__name__)

FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}


def default_log_path(run_id: str) -> Path:
    return LOG_DIR / f"{run_id}.mcap"


def collect_run_metadata(**fields) -> dict[str, str]:
    """Metadata for a run: the caller's fields plus git revision and package versions."""
    out = {k: str(v) for k, v in fields.items()}
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).resolve().parent
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        if rev.returncode == 0:
            out.setdefault("git_revision", rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else ""))
    except (OSError, subprocess.SubprocessError):
        pass
    out.setdefault("python", sys.version.split()[0])
    for package in ("heli-sitl", "pymavlink", "eclipse-zenoh", "mcap", "numpy"):
        try:
            out.setdefault(f"version.{package}", importlib_metadata.version(package))
        except importlib_metadata.PackageNotFoundError:
            pass
    return out


def _new_writer(stream) -> Writer:
    writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=COMPRESSION, index_types=WRITER_INDEXES)
    writer.start(profile="", library="heli-sitl recorder")
    return writer


@dataclasses.dataclass
class RecorderStats:
    frames: int = 0
    logs: int = 0
    other: int = 0  # samples on keys that are neither frames nor logs
    json: int = 0  # JSON twins written (the rest decimated away)
    stamps_ignored: int = 0  # own stamps too far from the clock: logged at the clock instead
    stamps_behind: int = 0  # log times raised to the channel's last (order kept per channel)
    clock_refused: int = 0  # simulator stamps that would have jumped the clock
    write_errors: int = 0  # samples the writer refused (counted, never fatal)
    lost: int = 0  # frames of the vehicle's sources missing by their sequence numbers (module doc)
    loss_events: int = 0  # jumps in a sequence number of any source
    lost_by_source: dict = dataclasses.field(default_factory=dict)  # "<s>/<c>" -> frames missing
    lost_steps: int = 0  # the simulator's control frames (ODOMETRY) missing, from their stamps and dt
    counters: LinkCounters = dataclasses.field(default_factory=LinkCounters)
    last_time_usec: int = 0
    cpu_s: float = 0.0  # CPU time of the recording loop (its thread)
    process_cpu_s: float = 0.0  # of the whole process (zenoh's threads too; in a thread: everything)
    wall_s: float = 0.0


class SequenceGaps:
    """Frames missing from each source, from the 8-bit MAVLink sequence numbers (module doc).

    A sender's frames reach the recorder out of order: the per-frame messages come in ~20 ms
    batches per name (:class:`helisitl.transport.bus.FrameBatcher`), telemetry as it is sent. So a
    number skipped is only missing until it arrives; it is lost once the newest number is
    :data:`REORDER_WINDOW` past it, or when the recording ends without it."""

    def __init__(self, vehicle_sysid: int = VEHICLE_SYSID):
        self.vehicle_sysid = vehicle_sysid
        self._high: dict[tuple[int, int], int] = {}  # source -> its newest sequence number, unwrapped
        self._missing: dict[tuple[int, int], set] = {}  # source -> numbers skipped, still in the window
        self.lost: dict[tuple[int, int], int] = {}
        self.events = 0

    def note(self, frame) -> None:
        if len(frame) < 7:
            return
        if frame[0] == MAGIC_V2:
            seq, source = frame[4], (frame[5], frame[6])
        elif frame[0] == MAGIC_V1:
            seq, source = frame[2], (frame[3], frame[4])
        else:
            return
        high = self._high.get(source)
        if high is None:
            self._high[source], self._missing[source] = seq, set()
            self.lost.setdefault(source, 0)
            return
        delta = ((seq - high + 128) & 0xFF) - 128  # -128 .. 127 from the newest
        missing = self._missing[source]
        if delta < 0:
            missing.discard(high + delta)  # a late frame (or a repeat): no longer missing
            return
        if delta == 0:
            return
        if delta > 1:
            self.events += 1
            missing.update(range(high + 1, high + delta))
        high += delta
        self._high[source] = high
        if missing:
            floor = high - REORDER_WINDOW
            gone = [n for n in missing if n < floor]
            if gone:
                missing.difference_update(gone)
                self.lost[source] += len(gone)

    def close(self) -> None:
        """The recording ends: what is still missing never came."""
        for source, missing in self._missing.items():
            self.lost[source] += len(missing)
            missing.clear()

    def into(self, stats: "RecorderStats") -> None:
        stats.lost = sum(n for (sysid, _), n in self.lost.items() if sysid == self.vehicle_sysid)
        stats.loss_events = self.events
        stats.lost_by_source = {f"{s}/{c}": n for (s, c), n in sorted(self.lost.items()) if n}


class StepGaps:
    """The simulator's control frames missing, from the ODOMETRY stamps and the control period."""

    def __init__(self, dt_us: int):
        self.dt_us = dt_us
        self.first = self.last = None
        self.seen = 0

    @classmethod
    def from_metadata(cls, metadata: dict | None) -> "StepGaps | None":
        try:
            dt_us = round(float((metadata or {})["dt"]) * 1e6)
        except (KeyError, TypeError, ValueError):
            return None
        return cls(dt_us) if dt_us > 0 else None

    def note(self, frame) -> None:
        if len(frame) < HEADER_V2 + 1 or frame[0] != MAGIC_V2:
            return
        stamp = int.from_bytes(frame[HEADER_V2 : HEADER_V2 + min(8, frame[1])], "little")  # time_usec leads
        if self.last is None:
            self.first = self.last = stamp
            self.seen = 1
        elif stamp > self.last:  # a re-sent state (same stamp) or a late one counts once
            self.last = stamp
            self.seen += 1

    @property
    def lost(self) -> int:
        if self.last is None:
            return 0
        return max(0, (self.last - self.first) // self.dt_us + 1 - self.seen)


def sample_frames(payload) -> list:
    """The frames of one bus sample: one frame, or a batch of whole frames back to back
    (:func:`~helisitl.protocol.frames.split_frames`). A sample that does not end on a whole frame is
    one bad frame, as a bus subscription drops it whole: a good frame with junk after it (issue 12's
    hostile frames) must not pass for its sender's, nor its number count as that sender's."""
    n = frame_length(payload)
    if n is None or n >= len(payload):
        return [payload]
    frames = split_frames(payload)
    last = frames[-1]
    return frames if frame_length(last) == len(last) else [payload]


def _small_int(value) -> int:
    return value if isinstance(value, int) and 0 <= value < 1 << 31 else 0


class _Channel:
    """One message of one source: its raw and JSON channel ids and where its log time stands."""

    __slots__ = ("json_id", "json_period", "json_slot", "last_ns", "layout", "raw_id")

    def __init__(self, layout, raw_id: int, json_id: int | None, json_period: int):
        self.layout, self.raw_id, self.json_id, self.json_period = layout, raw_id, json_id, json_period
        self.json_slot = -1
        self.last_ns = 0


class _Source:
    """One bus key ``<sysid>/<compid>/mav/<NAME>``. Its channels, made on first use, are those of
    its sender ``<sysid>/<compid>``: a frame is filed by its own id whichever key carried it (a
    per-frame bundle carries several kinds under its first frame's key)."""

    __slots__ = ("channels", "is_clock", "name", "sender", "tail")

    def __init__(self, tail: str, name: str, is_clock: bool, channels: dict):
        self.tail, self.name, self.is_clock = tail, name, is_clock
        self.channels = channels  # msgid (or "bad <name>") -> _Channel, shared by the sender's keys
        self.sender = _ids_of(*tail.split("/"))  # (sysid, compid) the key names; None if not ids


def _ids_of(sysid: str, compid: str) -> tuple[int, int] | None:
    """A key's ``<sysid>/<compid>`` as MAVLink ids; None for anything else (keys are anyone's text)."""

    def one(text: str) -> int | None:
        return int(text) if text.isascii() and text.isdigit() and len(text) <= 3 and int(text) <= 255 else None

    ids = one(sysid), one(compid)
    return None if None in ids else ids


def json_periods(rate_hz: float | None, rates: dict[str, float] | None) -> tuple[int | None, dict[str, int | None]]:
    """(default, per message name) JSON periods in ns: 0 = every message, None = no JSON. ``rates`` adds to
    and overrides :data:`DEFAULT_JSON_RATES`; ``rate_hz`` is for every other message (None: all)."""

    def period(hz):
        if hz is None or hz == float("inf"):
            return 0
        if not hz > 0:
            return None
        return max(1, round(1e9 / hz))

    return period(rate_hz), {name: period(hz) for name, hz in {**DEFAULT_JSON_RATES, **(rates or {})}.items()}


class McapSink:
    """Writes bus samples into an MCAP file: channel bookkeeping, log_time, decimated JSON.

    ``json_rates``: JSON twins per channel and simulated second by message name (None: every message;
    0: none), over :data:`DEFAULT_JSON_RATES` (e.g. ``{"ODOMETRY": 1000}``); ``json_rate_hz``: the
    same for every other message (default None: a twin per frame)."""

    def __init__(
        self,
        path: Path,
        metadata: dict[str, str] | None = None,
        *,
        json_rate_hz: float | None = None,
        json_rates: dict[str, float] | None = None,
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self.writer = _new_writer(self._file)
        if metadata:
            self.writer.add_metadata(RUN_METADATA, {str(k): str(v) for k, v in metadata.items()})
        self.stats = RecorderStats()
        self._decoder = FrameDecoder(self.stats.counters)
        self._layouts = layouts()
        self._json_default, self._json_by_name = json_periods(json_rate_hz, json_rates)
        self._schemas: dict[str, int] = {}
        self._routes: dict[str, tuple] = {}  # bus key -> what to do with its samples
        self._sender_channels: dict[str, dict] = {}  # "<sysid>/<compid>" -> its channels by msgid
        self._clock = 0  # ns: the simulator's newest stamp
        self._clock_set = False
        # f(frame, source): each valid frame of a watched sample whose header ids are those its key names
        # (the recorder's loss counts: a broken frame or one claiming other ids must neither fake nor hide one)
        self.on_sender_frame = None
        self.writer.flush()  # the header and metadata are on disk before the first frame
        self._last_flush = time.monotonic()

    def _schema_id(self, name: str, schema: dict) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self.writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._schemas[name] = sid
        return sid

    def _route(self, key: str) -> tuple:
        # heli/<run>/<sysid>/<compid>/mav/<NAME>   or   heli/<run>/log/<name>
        parts = key.split("/")
        if len(parts) == 6 and parts[4] == "mav":
            tail = f"{parts[2]}/{parts[3]}"
            channels = self._sender_channels.get(tail)
            if channels is None:
                channels = {}
                if len(self._sender_channels) < 1 << 16:  # ids are the sender's choice: bounded
                    self._sender_channels[tail] = channels
            route = ("mav", _Source(tail, parts[5], parts[3] == str(CLOCK_COMPID), channels))
        elif len(parts) == 4 and parts[2] == "log":
            sid = self._schema_id("foxglove.Log", FOXGLOVE_LOG_SCHEMA)
            channel = _Channel(None, self.writer.register_channel(f"/log/{parts[3]}", "json", sid), None, 0)
            route = ("log", channel)
        else:
            route = ("other",)
        if len(self._routes) < 1 << 16:  # keys are the sender's choice: do not grow without bound
            self._routes[key] = route
        return route

    def _new_channel(self, source: _Source, msgid: int) -> _Channel:
        layout = self._layouts[msgid]
        tail = f"{source.tail}/{layout.name}"  # trust the frame's name over the key's
        period = self._json_by_name.get(layout.name, self._json_default)
        json_id = None
        if period is not None:
            sid = self._schema_id(f"mavlink.{layout.name}", layout.json_schema())
            json_id = self.writer.register_channel(f"/mav/{tail}", "json", sid)
        channel = _Channel(layout, self.writer.register_channel(f"/raw/{tail}", RAW_ENCODING, 0), json_id, period)
        source.channels[msgid] = channel
        return channel

    def _bad_channel(self, source: _Source) -> _Channel:
        channel = source.channels.get("bad " + source.name)
        if channel is None:
            raw = self.writer.register_channel(f"/bad/{source.tail}/{source.name}", RAW_ENCODING, 0)
            channel = source.channels["bad " + source.name] = _Channel(None, raw, None, 0)
        return channel

    def write(self, key: str, payload: bytes, wall_ns: int, watched: bool = False) -> None:
        """One bus sample; ``watched``: its frames go to :attr:`on_sender_frame` (a sample not relayed)."""
        route = self._routes.get(key) or self._route(key)
        kind = route[0]
        try:
            if kind == "mav":
                watch = self.on_sender_frame if watched and route[1].sender is not None else None
                for frame in sample_frames(payload):  # a batch: each frame on its own channel
                    self._write_frame(route[1], frame, wall_ns, watch)
            elif kind == "log":
                self._write_log(route[1], payload, wall_ns)
            else:
                self.stats.other += 1
        except Exception:  # noqa: BLE001 - one sample must never end the recording; counted
            self.stats.write_errors += 1

    def _log_time(self, channel: _Channel, stamp: int | None, from_clock: bool) -> int:
        """Log time of a message with own stamp ``stamp`` (ns or None) on ``channel`` (module doc)."""
        clock = self._clock
        if stamp is None:
            t = clock
        else:
            if from_clock and stamp > clock:
                if stamp - clock <= MAX_CLOCK_STEP_NS or (not self._clock_set and stamp < 1 << 63):
                    self._clock = clock = stamp
                    self.stats.last_time_usec = stamp // 1000
                else:
                    self.stats.clock_refused += 1
            self._clock_set = self._clock_set or from_clock
            if stamp >= 0 and -STAMP_BEHIND_NS <= stamp - clock <= STAMP_AHEAD_NS:
                t = stamp
            else:
                t = clock
                self.stats.stamps_ignored += 1
        if t < channel.last_ns:
            t = channel.last_ns
            self.stats.stamps_behind += 1
        channel.last_ns = t
        return t

    def _write_frame(self, source: _Source, frame: bytes, wall_ns: int, watch=None) -> None:
        msgid = self._decoder.validate(frame)
        if msgid is None:
            channel = self._bad_channel(source)
            self.writer.add_message(channel.raw_id, self._log_time(channel, None, False), frame, wall_ns)
            return
        if watch is not None and source.sender == (
            (frame[5], frame[6]) if frame[0] == MAGIC_V2 else (frame[3], frame[4])
        ):
            watch(frame, source)
        channel = source.channels.get(msgid) or self._new_channel(source, msgid)
        layout = channel.layout
        header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
        stamp = None
        if layout.stamp_struct is not None:
            if frame[1] >= layout.stamp_offset + layout.stamp_struct.size:
                stamp = layout.stamp_struct.unpack_from(frame, header + layout.stamp_offset)[0] * layout.stamp_ns
            else:
                stamp = layout.stamp(frame[header : header + frame[1]])
        t = self._log_time(channel, stamp, source.is_clock)
        self.writer.add_message(channel.raw_id, t, frame, wall_ns)
        self.stats.frames += 1
        if channel.json_id is None:
            return
        if channel.json_period:  # the first message of each slot of simulated time
            slot = t // channel.json_period
            if slot == channel.json_slot:
                return
            channel.json_slot = slot
        items = layout.unpack(frame[header : header + frame[1]])
        self.writer.add_message(channel.json_id, t, layout.to_json(items).encode(), wall_ns)
        self.stats.json += 1

    def _write_log(self, channel: _Channel, payload: bytes, wall_ns: int) -> None:
        try:
            record = json.loads(payload)
            if not isinstance(record, dict):
                raise ValueError
        except Exception:  # noqa: BLE001 - not a JSON object (or absurdly nested): keep the text
            record = {"message": payload.decode("utf-8", errors="replace")}
        stamp = record.get("time_usec")
        stamp = stamp * 1000 if isinstance(stamp, int) and not isinstance(stamp, bool) else None
        log_ns = self._log_time(channel, stamp, False)  # a process's own time, checked against the clock
        entry = {
            "timestamp": {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000},
            "level": _small_int(record.get("level", 2)),
            "message": str(record.get("message", "")),
            "name": str(record.get("name", "")),
            "file": str(record.get("file", "")),
            "line": _small_int(record.get("line", 0)),
        }
        self.writer.add_message(channel.raw_id, log_ns, json.dumps(entry).encode(), wall_ns)
        self.stats.logs += 1

    def maybe_flush(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= FLUSH_INTERVAL_S:
            self.writer.flush()
            self._last_flush = now

    def finish(self) -> RecorderStats:
        s = self.stats
        counts = {"frames": s.frames, "logs": s.logs, "other": s.other, "last_time_usec": s.last_time_usec,
                  "json": s.json, "json_rate_hz": _rate_text(self._json_default),
                  "stamps_ignored": s.stamps_ignored, "stamps_behind": s.stamps_behind,
                  "clock_refused": s.clock_refused, "write_errors": s.write_errors,
                  "lost": s.lost, "loss_events": s.loss_events, "lost_steps": s.lost_steps,
                  "cpu_s": f"{s.cpu_s:.3f}", "process_cpu_s": f"{s.process_cpu_s:.3f}",
                  "wall_s": f"{s.wall_s:.3f}"}  # fmt: skip
        counts.update({f"json_rate_hz.{name}": _rate_text(p) for name, p in self._json_by_name.items()})
        counts.update({f"rx.{k}": v for k, v in s.counters.as_dict().items()})
        counts.update({f"lost.{source}": n for source, n in s.lost_by_source.items()})
        try:
            self.writer.add_metadata(RECORDER_METADATA, {k: str(v) for k, v in counts.items()})
        finally:
            self.writer.finish()
            self._file.close()
        return s


def _rate_text(period: int | None) -> str:
    return "0" if period is None else "all" if period == 0 else f"{1e9 / period:g}"


class Recorder:
    """Records one run from a :class:`Bus` until :meth:`stop` (thread-safe) is called."""

    def __init__(
        self,
        bus: Bus,
        path: str | Path | None = None,
        metadata: dict[str, str] | None = None,
        *,
        stop_when_gone: str | None = None,
        json_rate_hz: float | None = None,
        json_rates: dict[str, float] | None = None,
        vehicle_sysid: int = VEHICLE_SYSID,
    ):
        self.bus = bus
        self.gaps = SequenceGaps(vehicle_sysid)
        self.steps = StepGaps.from_metadata(metadata)
        self.path = Path(path) if path is not None else default_log_path(bus.run_id)
        self._subscription: FrameSubscription = bus.subscribe_frames(
            run_key(bus.run_id), absolute=True, capacity=INBOX_CAPACITY
        )
        self._sink = McapSink(self.path, metadata, json_rate_hz=json_rate_hz, json_rates=json_rates)
        self._sink.on_sender_frame = self._note_frame  # the sink splits and validates once, for both
        self._stop = threading.Event()
        self._watch = bus.watch_peers(name=stop_when_gone) if stop_when_gone else None

    @property
    def stats(self) -> RecorderStats:
        return self._sink.stats

    def stop(self) -> None:
        self._stop.set()

    def _drain(self) -> int:
        write = self._sink.write
        n = 0
        wall_ns = time.time_ns()
        for key, payload, relayed in self._subscription.drain_raw(4096, relayed=True):
            write(key, payload, wall_ns, not relayed)
            n += 1
        return n

    def _note_frame(self, frame: bytes, source) -> None:
        """A good frame of its key's own sender: its sequence number (and the simulator's state stamps)
        tell of loss (issue 12: a 100k burst of hostile frames faked "lost at least 241056 frames")."""
        self.gaps.note(frame)
        if self.steps is not None and source.is_clock and source.name == "ODOMETRY":
            self.steps.note(frame)

    def _watched_peer_gone(self) -> bool:
        event = self._watch.recv(0) if self._watch is not None else None
        return event is not None and not event.alive

    def _linger(self) -> None:
        # Asked to stop right as a run ends: frames may still be on their way. Keep
        # draining until the bus has been quiet for LINGER_S (at most LINGER_MAX_S).
        now = time.monotonic()
        quiet_until, give_up = now + LINGER_S, now + LINGER_MAX_S
        while now < give_up:
            if self._drain():
                quiet_until = time.monotonic() + LINGER_S
            elif now >= quiet_until:
                return
            else:
                time.sleep(0.005)
            now = time.monotonic()

    def run(self) -> RecorderStats:
        """Record until stopped; always finishes the file."""
        cpu0, process0, wall0 = time.thread_time(), time.process_time(), time.monotonic()
        try:
            while not self._stop.is_set():
                if self._drain() == 0:
                    if self._watched_peer_gone():
                        break
                    time.sleep(0.005)  # idle: let samples batch up rather than wake per sample
                self._sink.maybe_flush()
            self._linger()
        finally:
            self._subscription.close()
            self._sink.stats.cpu_s = time.thread_time() - cpu0
            self._sink.stats.process_cpu_s = time.process_time() - process0
            self._sink.stats.wall_s = time.monotonic() - wall0
            stats = self._sink.stats
            self.gaps.close()
            self.gaps.into(stats)
            stats.lost_steps = self.steps.lost if self.steps is not None else 0
            if stats.lost or stats.lost_steps:
                log.error("lost at least %d frames of the vehicle (%s), %d control steps", stats.lost,
                          stats.lost_by_source, stats.lost_steps)  # fmt: skip
            stats = self._sink.finish()
        return stats


class RecorderThread:
    """A :class:`Recorder` running in a background thread of a process that has a Bus."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self._result: RecorderStats | None = None
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self):
        self._result = self.recorder.run()

    def stop(self, timeout: float = 10.0) -> RecorderStats | None:
        self.recorder.stop()
        self._thread.join(timeout)
        return self._result


def start_recorder(bus: Bus, path: str | Path | None = None, metadata: dict[str, str] | None = None) -> RecorderThread:
    """Record ``bus``'s run in a thread; ``.stop()`` finishes the file and returns the stats."""
    return RecorderThread(Recorder(bus, path, metadata))


def record(
    run_id: str,
    path: str | Path | None = None,
    *,
    config: BusConfig | None = None,
    metadata: dict[str, str] | None = None,
    stop_when_gone: str | None = None,
    name: str = "recorder",
    sysid: int = 0,
    compid: int = 0,
    json_rate_hz: float | None = None,
    json_rates: dict[str, float] | None = None,
) -> RecorderStats:
    """Record a run in this process until SIGINT/SIGTERM (or the watched peer leaves).

    The recorder's liveliness token appears only once it is subscribed, so a launcher
    that waits for the peer ``recorder`` loses no frame.
    """
    with Bus(run_id, sysid, compid, name, config, liveliness=False) as bus:
        recorder = Recorder(
            bus, path, metadata, stop_when_gone=stop_when_gone, json_rate_hz=json_rate_hz, json_rates=json_rates
        )
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda *_: recorder.stop())
        try:
            bus.announce()
            return recorder.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


# -- reading ------------------------------------------------------------------------


class LogReader:
    """Iterates a recorded file as ``(topic, log_time_ns, data)``; ``data`` is the raw frame
    (bytes) on ``mavlink2`` channels and a dict on JSON channels.

    A finished file is read with mcap's seeking reader, in log_time order. A file without
    a valid footer (the recorder was killed) is streamed up to its last complete chunk,
    in file order unless ``order="log_time"`` (then sorted in memory); ``truncated`` is
    True for such a file.
    """

    def __init__(self, path: str | Path, *, topics=None, order: str = "log_time"):
        self.path = Path(path)
        self.truncated = False
        self._metadata: dict[str, dict[str, str]] | None = None
        self._topics = topics
        self._order = order
        self._seekable = self._probe()

    def _probe(self) -> bool:
        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is None:
                    raise McapError("no summary")
                self._metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            return True
        except Exception:  # noqa: BLE001 - any failure means: read it as a stream
            self.truncated = True
            return False

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (for a truncated file, found by streaming it once)."""
        if self._metadata is None:
            self._stream(messages=False)
        return self._metadata

    def _wanted(self, topic: str) -> bool:
        if self._topics is None:
            return True
        if callable(self._topics):
            return self._topics(topic)
        return topic.startswith(tuple(self._topics))

    @staticmethod
    def _data(channel, message):
        if channel.message_encoding == "json":
            return json.loads(message.data)
        return bytes(message.data)

    def __iter__(self):
        if self._seekable:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                in_time_order = self._order == "log_time"
                for _schema, channel, message in reader.iter_messages(log_time_order=in_time_order):
                    if self._wanted(channel.topic):
                        yield channel.topic, message.log_time, self._data(channel, message)
            return
        if self._order == "log_time":
            yield from sorted(self._stream(), key=lambda r: r[1])
        else:  # lazily: a reader that stops early (count_messages' at_most) does not read a growing file whole
            yield from self._records()

    def _stream(self, messages: bool = True) -> list:
        return list(self._records(messages))

    def _records(self, messages: bool = True):
        """(topic, log_time, data) of each message of a stream, up to the last complete record; the
        metadata records are known once the stream has been read to its end."""
        metadata = {}
        channels: dict[int, Channel] = {}
        with open(self.path, "rb") as f:
            records = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    record = next(records)
                except Exception:  # noqa: BLE001 - StopIteration, or the garbage tail of a killed writer's file
                    break
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if messages and channel is not None and self._wanted(channel.topic):
                        yield channel.topic, record.log_time, self._data(channel, record)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
        self._metadata = metadata


def read_log(path: str | Path, *, topics=None, order: str = "log_time") -> LogReader:
    """Tolerant reader of a recorded file; see :class:`LogReader`.

    ``topics``: None (all), a tuple of topic prefixes, or a predicate on the topic."""
    return LogReader(path, topics=topics, order=order)


@dataclasses.dataclass
class RecoverResult:
    messages: int
    channels: int
    truncated: bool


def recover(src: str | Path, dst: str | Path) -> RecoverResult:
    """Rewrite a possibly truncated file with a valid index and footer.

    Every record up to the last complete chunk is kept: schemas, channels, messages,
    metadata and attachments."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("recover writes a new file; give a different output path")
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    messages = 0
    truncated = False
    tmp = dst.with_name(dst.name + ".part")
    with open(src, "rb") as f, open(tmp, "wb") as out:
        writer = _new_writer(out)
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    if record.id not in schema_ids:  # finished files repeat schemas in the summary
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    pending_channels[record.id] = record
                elif isinstance(record, Message):
                    new_id = channel_ids.get(record.channel_id)
                    if new_id is None:
                        ch = pending_channels.get(record.channel_id)
                        if ch is None:
                            continue
                        new_id = writer.register_channel(
                            ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0), dict(ch.metadata)
                        )
                        channel_ids[record.channel_id] = new_id
                    writer.add_message(new_id, record.log_time, record.data, record.publish_time, record.sequence)
                    messages += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type, record.data
                    )
        except Exception:  # noqa: BLE001 - stop at the first incomplete or corrupt record
            truncated = True
        writer.finish()
    os.replace(tmp, dst)
    return RecoverResult(messages, len(channel_ids), truncated)


def rewrite_json(
    src: str | Path, dst: str | Path, *, json_rate_hz: float | None = None, json_rates: dict[str, float] | None = None
) -> RecoverResult:
    """Copy a log with its JSON twins made anew from the raw frames, at ``json_rate_hz`` for every message
    (default None: every frame) and ``json_rates`` by name, for a viewer that should plot every step.
    Raw frames, logs, metadata and log times are kept; a truncated input is read up to its last complete
    chunk (``truncated``)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("rewrite_json writes a new file; give a different output path")
    # here a bare rate is for every message, the per-step ones included
    rates = {**dict.fromkeys(PER_STEP_MESSAGES, json_rate_hz), **(json_rates or {})}
    default, by_name = json_periods(json_rate_hz, rates)
    by_id = {layout.name: layout for layout in layouts().values()}
    schema_ids: dict[int, int] = {0: 0}
    channels: dict[int, Channel] = {}
    out_channels: dict[int, _Channel | int | None] = {}  # source channel -> _Channel (raw), id, None (dropped)
    schemas: dict[str, int] = {}
    messages = 0
    truncated = False
    tmp = dst.with_name(dst.name + ".part")
    with open(src, "rb") as f, open(tmp, "wb") as out:
        writer = _new_writer(out)

        def target(record: Message):
            if record.channel_id in out_channels:
                return out_channels[record.channel_id]
            ch = channels.get(record.channel_id)
            made = None
            if ch is not None and not ch.topic.startswith("/mav/"):
                name = ch.topic.rsplit("/", 1)[-1]
                layout = by_id.get(name) if ch.topic.startswith("/raw/") else None
                raw_id = writer.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                 dict(ch.metadata))  # fmt: skip
                made = raw_id
                if layout is not None:
                    period = by_name.get(name, default)
                    json_id = None
                    if period is not None:
                        if layout.name not in schemas:
                            schemas[layout.name] = writer.register_schema(
                                f"mavlink.{layout.name}", "jsonschema", json.dumps(layout.json_schema()).encode()
                            )
                        json_id = writer.register_channel("/mav/" + ch.topic[len("/raw/"):], "json",
                                                          schemas[layout.name])  # fmt: skip
                    made = _Channel(layout, raw_id, json_id, period or 0)
            out_channels[record.channel_id] = made
            return made

        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    if record.id not in schema_ids and not record.name.startswith("mavlink."):
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    made = target(record)
                    if made is None:
                        continue
                    t = record.log_time
                    if isinstance(made, int):
                        writer.add_message(made, t, record.data, record.publish_time, record.sequence)
                        messages += 1
                        continue
                    writer.add_message(made.raw_id, t, record.data, record.publish_time, record.sequence)
                    messages += 1
                    if made.json_id is None or (made.json_period and t // made.json_period == made.json_slot):
                        continue
                    if made.json_period:
                        made.json_slot = t // made.json_period
                    frame = record.data
                    header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
                    text = made.layout.to_json(made.layout.unpack(frame[header : header + frame[1]]))
                    writer.add_message(made.json_id, t, text.encode(), record.publish_time)
                    messages += 1
                elif isinstance(record, Metadata):
                    metadata = dict(record.metadata)
                    if record.name == RECORDER_METADATA:  # the twins' rate is now this file's
                        metadata = {k: v for k, v in metadata.items() if not k.startswith("json_rate_hz")}
                        metadata["json_rate_hz"] = _rate_text(default)
                        metadata.update({f"json_rate_hz.{n}": _rate_text(p) for n, p in by_name.items()})
                        metadata["json_rewritten"] = "heli-log json"
                    writer.add_metadata(record.name, metadata)
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type, record.data
                    )
        except Exception:  # noqa: BLE001 - stop at the first incomplete or corrupt record
            truncated = True
        writer.finish()
    os.replace(tmp, dst)
    return RecoverResult(messages, sum(1 for c in out_channels.values() if c is not None), truncated)


def count_messages(path: str | Path, at_most: int | None = None) -> int:
    """Messages in a file, finished or not (a quick check for tests and tools); ``at_most``: stop counting
    there, having read only the start of the file (a growing log of a fast run takes seconds to read whole)."""
    return sum(1 for _ in itertools.islice(read_log(path, order="file"), at_most))


__all__ = [
    "LogReader",
    "McapSink",
    "Recorder",
    "RecorderStats",
    "RecorderThread",
    "RecoverResult",
    "collect_run_metadata",
    "count_messages",
    "default_log_path",
    "read_log",
    "record",
    "recover",
    "rewrite_json",
    "start_recorder",
]
