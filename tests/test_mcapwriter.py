"""The thin per-message writer (helisitl/logs/mcapwriter.py) writes the stock mcap Writer's file byte for byte,
refuses a bad message without changing the file, and keeps nothing per message once a chunk is written."""

import io
import random
import tracemalloc

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from helisitl.logs.channels import new_writer
from helisitl.logs.chunkindexes import compact_chunk_indexes
from helisitl.logs.mcapwriter import ChunkBuffer, LogWriter


def _write(cls, chunk_size: int, messages, *, compression=CompressionType.ZSTD, flush_every: int = 0) -> bytes:
    out = io.BytesIO()
    w = compact_chunk_indexes(cls(out, chunk_size=chunk_size, compression=compression, index_types=IndexType.ALL))
    w.start(profile="", library="test")
    w.add_metadata("run", {"a": "1"})
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(f"/c{i}", "json" if i % 2 else "mavlink2", sid if i % 2 else 0) for i in range(5)]
    for n, (c, t, data, pub) in enumerate(messages):
        w.add_message(channels[c], t, data, pub)
        if n == len(messages) // 2:
            late = w.register_channel("/late", "mavlink2", 0)  # a channel registered mid-chunk
            channels.append(late)
        if flush_every and n % flush_every == flush_every - 1:
            w.flush()
    w.finish()
    return out.getvalue()


def _messages(n: int, seed: int = 3):
    rnd = random.Random(seed)
    out, t = [], 1_000_000
    for i in range(n):
        t += rnd.choice((0, 1000, 4000))
        c = rnd.randrange(6 if i > n // 2 else 5)
        jitter = -rnd.randrange(5000) if rnd.random() < 0.05 else 0  # out of order now and then
        out.append((c, t + jitter, rnd.randbytes(rnd.randrange(1, 300)), 1_700_000_000_000_000_000 + i))
    return out


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
@pytest.mark.parametrize("chunk_size,flush_every", [(1 << 20, 0), (4096, 0), (1 << 20, 97)])
def test_same_bytes_as_the_stock_writer(compression, chunk_size, flush_every):
    messages = _messages(3000)
    stock = _write(Writer, chunk_size, messages, compression=compression, flush_every=flush_every)
    thin = _write(LogWriter, chunk_size, messages, compression=compression, flush_every=flush_every)
    assert thin == stock
    read = list(make_reader(io.BytesIO(thin)).iter_messages(log_time_order=False))
    assert [(m.log_time, m.data) for _s, _c, m in read] == [(t, d) for _c, t, d, _p in messages]


def test_a_bad_message_is_refused_and_changes_nothing():
    messages = _messages(200)
    good = _write(LogWriter, 1 << 20, messages)
    out = io.BytesIO()
    w = compact_chunk_indexes(LogWriter(out, chunk_size=1 << 20, compression=CompressionType.ZSTD,
                                        index_types=IndexType.ALL))  # fmt: skip
    w.start(profile="", library="test")
    w.add_metadata("run", {"a": "1"})
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(f"/c{i}", "json" if i % 2 else "mavlink2", sid if i % 2 else 0) for i in range(5)]
    for n, (c, t, data, pub) in enumerate(messages):
        with pytest.raises((OverflowError, TypeError, Exception)):
            w.add_message(channels[c], 1 << 64, data, pub)  # a log time MCAP cannot hold
        with pytest.raises(TypeError):
            w.add_message(channels[c], t, "text, not bytes", pub)
        with pytest.raises(Exception):  # noqa: B017 - struct.error: a channel id past 16 bits
            w.add_message(70000, t, data, pub)
        w.add_message(channels[c], t, data, pub)
        if n == len(messages) // 2:
            channels.append(w.register_channel("/late", "mavlink2", 0))
    w.finish()
    assert out.getvalue() == good


def test_nothing_kept_per_message_once_its_chunk_is_written():
    out = io.BytesIO()
    w = compact_chunk_indexes(LogWriter(out, chunk_size=64 << 10, compression=CompressionType.ZSTD,
                                        index_types=IndexType.ALL))  # fmt: skip
    w.start(profile="", library="test")
    channel = w.register_channel("/c", "mavlink2", 0)
    frame = bytes(100)
    for i in range(20_000):  # warm: the first chunks, the index arrays' first growth
        w.add_message(channel, i, frame, i)
    out.seek(0)
    out.truncate()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(20_000, 220_000):  # ~380 chunks
        w.add_message(channel, i, frame, i)
    w.flush()
    out.seek(0)
    out.truncate()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 64 << 10, grown  # the chunk indexes' ~80 bytes a chunk, not ~20 MB of 200k messages


def test_the_run_logs_use_the_thin_path_and_an_unchunked_file_mcap_s_own():
    assert isinstance(new_writer(io.BytesIO())._Writer__chunk_builder, ChunkBuffer)  # else mcap moved its state
    messages = _messages(50)
    outs = []
    for cls in (Writer, LogWriter):
        out = io.BytesIO()
        w = cls(out, use_chunking=False, index_types=IndexType.ALL)
        w.start(profile="", library="test")
        c = w.register_channel("/c", "mavlink2", 0)
        for _c, t, data, pub in messages:
            w.add_message(c, t, data, pub)
        w.finish()
        outs.append(out.getvalue())
    assert outs[0] == outs[1]
