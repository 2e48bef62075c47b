"""The layout of a run's MCAP file, shared by every writer of it: the live recorder's sink, the in-process
log writer (:mod:`~helisitl.logs.logwrite`) and ``heli-log json`` (:func:`~helisitl.logs.logcopy.rewrite_json`).

Channels (``<s>/<c>`` is the source system/component):

- ``/raw/<s>/<c>/<NAME>``: every good frame as it was on the wire, schemaless, message encoding
  :data:`RAW_ENCODING` (replay it, or decode it with pymavlink);
- ``/mav/<s>/<c>/<NAME>``: its JSON twin, schema ``mavlink.<NAME>`` (JSON Schema generated from the dialect,
  :mod:`helisitl.protocol.jsonform`), decimated per channel by :meth:`MessageChannel.json_due`;
- ``/log/<process>``: log lines, schema ``foxglove.Log`` (:data:`FOXGLOVE_LOG_SCHEMA`);
- ``/bad/<s>/<c>/<NAME>``: frames that failed the receive checks, raw.

Metadata records: :data:`RUN_METADATA` (what the starter passes) and :data:`RECORDER_METADATA` (the
writer's counts, and the JSON rates as :func:`rate_text`).

JSON twins cost most of the writing (unpack, format, a second record, half the bytes), so the messages
sent every step (:data:`PER_STEP_MESSAGES`) get one at :data:`JSON_RATE_HZ`, the first of each
1/rate-second slot of simulated time (the same grid for every channel); every other message keeps a twin
per frame, as an event must never be decimated away. One rule for all three writers: :func:`json_periods`
turns rates into periods, :class:`MessageChannel` applies them.
"""

from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import CompressionType, IndexType, Writer

from helisitl.protocol.topics import BAD_PREFIX, FOXGLOVE_LOG_SCHEMA, JSON_PREFIX, LOG_PREFIX, RAW_PREFIX  # noqa: F401

from .chunkindexes import compact_chunk_indexes
from .mcapwriter import LogWriter

RAW_ENCODING = "mavlink2"
RUN_METADATA = "heli-sitl.run"
RECORDER_METADATA = "heli-sitl.recorder"
LOG_DIR = Path("logs")
# zstd with 1 MiB chunks: bench/bench_recorder.py measured lz4 23 % larger, higher zstd levels or 4 MiB chunks
# < 1.5 % smaller for 2-4x the compression time; at level 1 (.mcapwriter.ZSTD_LEVEL), not 3: as small, in half.
CHUNK_SIZE = 1 << 20
COMPRESSION = CompressionType.ZSTD
# Message indexes cost ~16 bytes per message (and little CPU with the thin writer of .mcapwriter), but C++
# readers (PlotJuggler, mcap::IndexedMessageReader) need them to read in time order: keep them.
WRITER_INDEXES = IndexType.ALL
# JSON twins of the messages sent every step: what a plot of a 1 kHz step needs; the others (telemetry at
# <= 50 Hz, acks, STATUSTEXT, mission traffic) keep a twin per frame: an event must never be decimated away
PER_STEP_MESSAGES = ("ODOMETRY", "HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH",
                     "HELI_CTRL_USER")  # fmt: skip
JSON_RATE_HZ = 50.0
DEFAULT_JSON_RATES = dict.fromkeys(PER_STEP_MESSAGES, JSON_RATE_HZ)


def default_log_path(run_id: str) -> Path:
    return LOG_DIR / f"{run_id}.mcap"


def new_writer(stream, library: str = "heli-sitl recorder") -> Writer:
    """An MCAP writer with the run logs' chunking, compression and indexes (the chunk indexes kept compact:
    :mod:`.chunkindexes`, the messages written by the thin path of :mod:`.mcapwriter`), started."""
    writer = compact_chunk_indexes(LogWriter(stream, chunk_size=CHUNK_SIZE, compression=COMPRESSION,
                                             index_types=WRITER_INDEXES))  # fmt: skip
    writer.start(profile="", library=library)
    return writer


def open_log(path, metadata: dict | None, library: str = "heli-sitl recorder"):
    """(file, started writer) of a new log at ``path`` (its folder made), with the run's metadata record."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stream = open(path, "wb")  # the log's owner closes it when it finishes
    writer = new_writer(stream, library)
    if metadata:
        writer.add_metadata(RUN_METADATA, {str(k): str(v) for k, v in metadata.items()})
    return stream, writer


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


def rate_text(period: int | None) -> str:
    """A JSON period as the metadata writes its rate: "0" (no twins), "all" (every frame) or Hz."""
    return "0" if period is None else "all" if period == 0 else f"{1e9 / period:g}"


class SchemaRegistry:
    """The JSON schemas of one writer, each registered once, by name."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self._ids: dict[str, int] = {}

    def id(self, name: str, schema: dict) -> int:
        sid = self._ids.get(name)
        if sid is None:
            sid = self._ids[name] = self.writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
        return sid


def json_channel(schemas: SchemaRegistry, tail: str, layout, period: int | None) -> int | None:
    """The ``/mav/<tail>`` twin channel of message ``layout`` (registered with its schema), None when its
    period says no twins."""
    if period is None:
        return None
    sid = schemas.id(f"mavlink.{layout.name}", layout.json_schema())
    return schemas.writer.register_channel(JSON_PREFIX + tail, "json", sid)


class MessageChannel:
    """One message of one source in the file: its raw channel, its JSON twin (None: no twin) and where the
    twin's decimation and the channel's log time stand."""

    __slots__ = ("json_id", "json_period", "json_slot", "last_ns", "layout", "raw_id")

    def __init__(self, layout, raw_id: int, json_id: int | None, json_period: int | None):
        self.layout, self.raw_id, self.json_id, self.json_period = layout, raw_id, json_id, json_period or 0
        self.json_slot = -1
        self.last_ns = 0

    def json_due(self, t: int) -> bool:
        """Whether the message logged at ``t`` (ns) gets a JSON twin: every one (period 0), else the first
        of each ``json_period``-ns slot of simulated time."""
        if self.json_id is None:
            return False
        if self.json_period:
            slot = t // self.json_period
            if slot == self.json_slot:
                return False
            self.json_slot = slot
        return True
