"""Copies of a run log, record by record: ``heli-log recover`` and ``heli-log json``.

Both walk the source as a stream (so a file without footer, from a killed recorder, is read up to its
last complete record) into a new file with a valid index and footer, through one copy routine
(:func:`copy_log`); what differs is what each keeps of a record (:class:`Copy`, :class:`JsonRewrite`).
The output is written beside the destination and renamed into place once finished.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from helisitl.protocol.frames import HEADER_V1, HEADER_V2, MAGIC_V2
from helisitl.protocol.jsonform import layouts

from .channels import (
    JSON_PREFIX,
    PER_STEP_MESSAGES,
    RAW_PREFIX,
    RECORDER_METADATA,
    MessageChannel,
    SchemaRegistry,
    json_channel,
    json_periods,
    new_writer,
    rate_text,
)


@dataclasses.dataclass
class RecoverResult:
    messages: int
    channels: int
    truncated: bool


class Copy:
    """What :func:`recover` keeps: every schema, channel (on its first message), message, metadata record
    and attachment, as it is."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.schema_ids: dict[int, int] = {0: 0}
        self.messages = 0

    def schema(self, record: Schema) -> None:
        if record.id not in self.schema_ids:  # finished files repeat schemas in the summary
            self.schema_ids[record.id] = self.writer.register_schema(record.name, record.encoding, record.data)

    def channel(self, ch: Channel):
        """The output channel of source channel ``ch`` (None: its messages are dropped)."""
        return self.writer.register_channel(ch.topic, ch.message_encoding, self.schema_ids.get(ch.schema_id, 0),
                                            dict(ch.metadata))  # fmt: skip

    def message(self, target, record: Message) -> None:
        self.writer.add_message(target, record.log_time, record.data, record.publish_time, record.sequence)
        self.messages += 1

    def metadata(self, record: Metadata) -> dict:
        return dict(record.metadata)


def copy_log(src: str | Path, dst: str | Path, make_copy, what: str) -> RecoverResult:
    """Copy ``src`` into ``dst`` through ``make_copy(writer)`` (a :class:`Copy`), stopping at the first
    incomplete or corrupt record (``truncated``)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{what} writes a new file; give a different output path")
    channels: dict[int, Channel] = {}
    targets: dict[int, object] = {}  # source channel id -> output channel (None: dropped)
    truncated = False
    tmp = dst.with_name(dst.name + ".part")
    with open(src, "rb") as f, open(tmp, "wb") as out:
        writer = new_writer(out)
        copy = make_copy(writer)
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    copy.schema(record)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    if record.channel_id not in targets:
                        ch = channels.get(record.channel_id)
                        if ch is None:
                            continue
                        targets[record.channel_id] = copy.channel(ch)
                    target = targets[record.channel_id]
                    if target is not None:
                        copy.message(target, record)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, copy.metadata(record))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type, record.data
                    )
        except Exception:  # noqa: BLE001 - stop at the first incomplete or corrupt record
            truncated = True
        writer.finish()
    os.replace(tmp, dst)
    return RecoverResult(copy.messages, sum(1 for t in targets.values() if t is not None), truncated)


def recover(src: str | Path, dst: str | Path) -> RecoverResult:
    """Rewrite a possibly truncated file with a valid index and footer.

    Every record up to the last complete chunk is kept: schemas, channels, messages,
    metadata and attachments."""
    return copy_log(src, dst, Copy, "recover")


class JsonRewrite(Copy):
    """What :func:`rewrite_json` keeps: raw frames, logs, metadata and log times; the JSON twins (their
    channels and ``mavlink.*`` schemas) are made anew from the raw frames at the given rates."""

    def __init__(self, writer: Writer, json_rate_hz: float | None, json_rates: dict[str, float] | None):
        super().__init__(writer)
        # here a bare rate is for every message, the per-step ones included
        rates = {**dict.fromkeys(PER_STEP_MESSAGES, json_rate_hz), **(json_rates or {})}
        self.default, self.by_name = json_periods(json_rate_hz, rates)
        self.layouts = {layout.name: layout for layout in layouts().values()}
        self.schemas = SchemaRegistry(writer)

    def schema(self, record: Schema) -> None:
        if not record.name.startswith("mavlink."):
            super().schema(record)

    def channel(self, ch: Channel):
        if ch.topic.startswith(JSON_PREFIX):
            return None
        raw_id = super().channel(ch)
        name = ch.topic.rsplit("/", 1)[-1]
        layout = self.layouts.get(name) if ch.topic.startswith(RAW_PREFIX) else None
        if layout is None:
            return raw_id
        period = self.by_name.get(name, self.default)
        json_id = json_channel(self.schemas, ch.topic[len(RAW_PREFIX) :], layout, period)
        return MessageChannel(layout, raw_id, json_id, period)

    def message(self, target, record: Message) -> None:
        if isinstance(target, int):
            super().message(target, record)
            return
        super().message(target.raw_id, record)
        if not target.json_due(record.log_time):
            return
        frame = record.data
        header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
        text = target.layout.to_json(target.layout.unpack(frame[header : header + frame[1]]))
        self.writer.add_message(target.json_id, record.log_time, text.encode(), record.publish_time)
        self.messages += 1

    def metadata(self, record: Metadata) -> dict:
        metadata = dict(record.metadata)
        if record.name == RECORDER_METADATA:  # the twins' rate is now this file's
            metadata = {k: v for k, v in metadata.items() if not k.startswith("json_rate_hz")}
            metadata["json_rate_hz"] = rate_text(self.default)
            metadata.update({f"json_rate_hz.{n}": rate_text(p) for n, p in self.by_name.items()})
            metadata["json_rewritten"] = "heli-log json"
        return metadata


def rewrite_json(
    src: str | Path, dst: str | Path, *, json_rate_hz: float | None = None, json_rates: dict[str, float] | None = None
) -> RecoverResult:
    """Copy a log with its JSON twins made anew from the raw frames, at ``json_rate_hz`` for every message
    (default None: every frame) and ``json_rates`` by name, for a viewer that should plot every step.
    Raw frames, logs, metadata and log times are kept; a truncated input is read up to its last complete
    chunk (``truncated``)."""
    return copy_log(src, dst, lambda writer: JsonRewrite(writer, json_rate_hz, json_rates), "rewrite_json")
