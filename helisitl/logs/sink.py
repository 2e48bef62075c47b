"""Bus samples into a run's MCAP file: the writing side of the recorder, without the bus.

:meth:`McapSink.write` takes one sample (its key, payload and wall-clock time) and files each frame on the
channels of :mod:`helisitl.logs.channels`; the live recorder (:mod:`helisitl.logs.recorder`) feeds it from
the bus, bench/bench_recorder.py from a recorded run's frames.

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

One channel per source and name rather than per name: the autopilot and a ground station both send
HEARTBEAT, and a plot should not mix them. Split logs (``split``, :mod:`helisitl.logs.parts`): a new part
starts before the simulator's ODOMETRY of a new control step once the current part is due. Durability: the
writer is flushed at least once per wall second (:meth:`McapSink.maybe_flush`), so a SIGKILL loses at most
about a second.
"""

import dataclasses
import json
import time
from pathlib import Path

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

from .channels import (
    BAD_PREFIX,
    FOXGLOVE_LOG_SCHEMA,
    LOG_PREFIX,
    RAW_ENCODING,
    RAW_PREFIX,
    RECORDER_METADATA,
    MessageChannel,
    SchemaRegistry,
    json_channel,
    json_periods,
    rate_text,
)
from .parts import PartedWriter, Split

FLUSH_INTERVAL_S = 1.0
CLOCK_COMPID = SIM_COMPID  # the simulator's component id: the run's clock
STAMP_AHEAD_NS = 1_000_000_000  # own stamps at most this far ahead of the clock are log times
STAMP_BEHIND_NS = 60_000_000_000  # ... and at most this far behind it (late delivery, module doc)
MAX_CLOCK_STEP_NS = 10_000_000_000  # the simulator's clock moves ~1 ms a frame; a bigger jump is refused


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
    lost: int = 0  # frames of the vehicle's sources missing by their sequence numbers (logs.loss)
    loss_events: int = 0  # jumps in a sequence number that lost frames (logs.loss)
    late_frames: int = 0  # frames that came behind a newer one of their source, filling a jump (not lost)
    lost_by_source: dict = dataclasses.field(default_factory=dict)  # "<s>/<c>" -> frames missing
    lost_steps: int = 0  # the simulator's control frames (ODOMETRY) missing, from their stamps and dt
    counters: LinkCounters = dataclasses.field(default_factory=LinkCounters)
    last_time_usec: int = 0
    parts: int = 1  # files written: more than one for a split log
    write_failed: str = ""  # why and where writing the file failed (the recording ended there); "" if it did not
    backlog_max: int = 0  # samples taken between two moments the subscription's queue was empty (>= its deepest)
    rss_peak_mb: float = 0.0  # the process's peak resident memory (the backlog's share of it shows here)
    cpu_s: float = 0.0  # CPU time of the recording loop (its thread)
    process_cpu_s: float = 0.0  # of the whole process (zenoh's threads too; in a thread: everything)
    wall_s: float = 0.0


def sample_frames(payload) -> list:
    """The frames of one bus sample: one frame, or a batch of whole frames back to back
    (:func:`~helisitl.protocol.frames.split_frames`). A sample that does not end on a whole frame is
    one bad frame, as a bus subscription drops it whole: a good frame with junk after it (a hostile
    frame) must not pass for its sender's, nor its number count as that sender's."""
    n = frame_length(payload)
    if n is None or n >= len(payload):
        return [payload]
    frames = split_frames(payload)
    last = frames[-1]
    return frames if frame_length(last) == len(last) else [payload]


def _small_int(value) -> int:
    return value if isinstance(value, int) and 0 <= value < 1 << 31 else 0


class LogWriteFailed(Exception):
    """The log's file refused a write (ENOSPC, EIO): the recording ends; the message says where and why."""


class _Source:
    """One bus key ``<sysid>/<compid>/mav/<NAME>``. Its channels, made on first use, are those of
    its sender ``<sysid>/<compid>``: a frame is filed by its own id whichever key carried it (a
    per-frame bundle carries several kinds under its first frame's key)."""

    __slots__ = ("channels", "is_clock", "name", "sender", "tail")

    def __init__(self, tail: str, name: str, is_clock: bool, channels: dict):
        self.tail, self.name, self.is_clock = tail, name, is_clock
        self.channels = channels  # msgid (or "bad <name>") -> MessageChannel, shared by the sender's keys
        self.sender = _ids_of(*tail.split("/"))  # (sysid, compid) the key names; None if not ids


def _ids_of(sysid: str, compid: str) -> tuple[int, int] | None:
    """A key's ``<sysid>/<compid>`` as MAVLink ids; None for anything else (keys are anyone's text)."""

    def one(text: str) -> int | None:
        return int(text) if text.isascii() and text.isdigit() and len(text) <= 3 and int(text) <= 255 else None

    ids = one(sysid), one(compid)
    return None if None in ids else ids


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
        split: Split | None = None,
    ):
        self.path = Path(path)
        self.writer = PartedWriter(self.path, metadata, "heli-sitl recorder", split)
        self.stats = RecorderStats()
        self._decoder = FrameDecoder(self.stats.counters)
        self._layouts = layouts()
        self._json_default, self._json_by_name = json_periods(json_rate_hz, json_rates)
        self._schemas = SchemaRegistry(self.writer)
        self._routes: dict[str, tuple] = {}  # bus key -> what to do with its samples
        self._sender_channels: dict[str, dict] = {}  # "<sysid>/<compid>" -> its channels by msgid
        self._clock = 0  # ns: the simulator's newest stamp
        self._clock_set = False
        # f(frame, source): each valid frame of a watched sample whose header ids are those its key names
        # (the recorder's loss counts: a broken frame or one claiming other ids must neither fake nor hide one)
        self.on_sender_frame = None
        self.writer.flush()  # the header and metadata are on disk before the first frame
        self._last_flush = time.monotonic()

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
            sid = self._schemas.id("foxglove.Log", FOXGLOVE_LOG_SCHEMA)
            channel = MessageChannel(None, self.writer.register_channel(LOG_PREFIX + parts[3], "json", sid), None, 0)
            route = ("log", channel)
        else:
            route = ("other",)
        if len(self._routes) < 1 << 16:  # keys are the sender's choice: do not grow without bound
            self._routes[key] = route
        return route

    def _new_channel(self, source: _Source, msgid: int) -> MessageChannel:
        layout = self._layouts[msgid]
        tail = f"{source.tail}/{layout.name}"  # trust the frame's name over the key's
        period = self._json_by_name.get(layout.name, self._json_default)
        json_id = json_channel(self._schemas, tail, layout, period)
        raw_id = self.writer.register_channel(RAW_PREFIX + tail, RAW_ENCODING, 0)
        channel = MessageChannel(layout, raw_id, json_id, period)
        source.channels[msgid] = channel
        return channel

    def _bad_channel(self, source: _Source) -> MessageChannel:
        channel = source.channels.get("bad " + source.name)
        if channel is None:
            raw = self.writer.register_channel(f"{BAD_PREFIX}{source.tail}/{source.name}", RAW_ENCODING, 0)
            channel = source.channels["bad " + source.name] = MessageChannel(None, raw, None, 0)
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
        except OSError as exc:  # the file, not the sample: nothing more can be written
            raise self._failed(exc) from None
        except Exception:  # noqa: BLE001 - one sample must never end the recording; counted
            self.stats.write_errors += 1

    def _failed(self, exc: OSError) -> LogWriteFailed:
        where = self.writer.paths[-1]
        reason = exc.strerror or str(exc)
        self.stats.write_failed = (f"writing {where} failed at {self._clock * 1e-9:.3f} s of simulated time: {reason}; "
                                   f"the parts before it are complete, it reads to its last complete chunk "
                                   f"(heli-log recover repairs it)")  # fmt: skip
        return LogWriteFailed(self.stats.write_failed)

    def _log_time(self, channel: MessageChannel, stamp: int | None, from_clock: bool) -> int:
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
        previous = channel.last_ns
        t = self._log_time(channel, stamp, source.is_clock)
        if source.is_clock and t > previous and layout.name == "ODOMETRY" and self.writer.due(t):
            self._cut(t)  # the simulator's state of a new control step opens the next part
        self.writer.add_message(channel.raw_id, t, frame, wall_ns)
        self.stats.frames += 1
        if not channel.json_due(t):
            return
        items = layout.unpack(frame[header : header + frame[1]])
        self.writer.add_message(channel.json_id, t, layout.to_json(items).encode(), wall_ns)
        self.stats.json += 1

    def _write_log(self, channel: MessageChannel, payload: bytes, wall_ns: int) -> None:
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

    def _cut(self, t: int) -> None:
        self.writer.cut(t)
        self.writer.flush()  # the new part's header, metadata and registrations on disk at once
        self._last_flush = time.monotonic()

    @property
    def paths(self) -> list[Path]:
        """The files written: the log, or the parts of a split log so far."""
        return self.writer.paths

    def maybe_flush(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= FLUSH_INTERVAL_S:
            try:
                self.writer.flush()
            except OSError as exc:
                raise self._failed(exc) from None
            self._last_flush = now

    def finish(self) -> RecorderStats:
        s = self.stats
        s.parts = len(self.writer.paths)
        if s.write_failed:  # no summary can go on a disk that refused the frames: the part is left as it stands
            self.writer.abandon()
            return s
        counts = {"frames": s.frames, "logs": s.logs, "other": s.other, "last_time_usec": s.last_time_usec,
                  "json": s.json, "json_rate_hz": rate_text(self._json_default),
                  "stamps_ignored": s.stamps_ignored, "stamps_behind": s.stamps_behind,
                  "clock_refused": s.clock_refused, "write_errors": s.write_errors,
                  "lost": s.lost, "loss_events": s.loss_events, "late_frames": s.late_frames,
                  "lost_steps": s.lost_steps, "backlog_max": s.backlog_max, "rss_peak_mb": f"{s.rss_peak_mb:.1f}",
                  "cpu_s": f"{s.cpu_s:.3f}", "process_cpu_s": f"{s.process_cpu_s:.3f}",
                  "wall_s": f"{s.wall_s:.3f}", "parts": s.parts}  # fmt: skip
        counts.update({f"json_rate_hz.{name}": rate_text(p) for name, p in self._json_by_name.items()})
        counts.update({f"rx.{k}": v for k, v in s.counters.as_dict().items()})
        counts.update({f"lost.{source}": n for source, n in s.lost_by_source.items()})
        try:
            self.writer.add_metadata(RECORDER_METADATA, {k: str(v) for k, v in counts.items()})
        finally:
            self.writer.finish()
        return s
