"""Long recordings stay flat: the writer's chunk indexes cost bytes, not Python objects, and the file is the
same byte for byte as the mcap package writes it."""

import io
import sys

from mcap.reader import make_reader
from mcap.writer import Writer

from helisitl.logs.channels import CHUNK_SIZE, COMPRESSION, WRITER_INDEXES, new_writer
from helisitl.logs.chunkindexes import CompactChunkIndexes
from helisitl.logs.sink import McapSink
from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameEncoder

mod = dialect.load()


def odometry(t_us: int):
    return mod.MAVLink_odometry_message(t_us, 1, 2, 0, 0, -10, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)


def write_chunks(writer: Writer, chunks: int, channels: int = 20) -> None:
    schema = writer.register_schema("s", "jsonschema", b"{}")
    ids = [writer.register_channel(f"/c/{k}", "json", schema) for k in range(channels)]
    t = 0
    for _ in range(chunks):
        for cid in ids:
            t += 1000
            writer.add_message(cid, t, b'{"x": 1}', t)
        writer._Writer__finalize_chunk()  # what the recorder's flush every wall second does


def test_the_file_is_the_mcap_package_s_byte_for_byte():
    plain, compact = io.BytesIO(), io.BytesIO()
    reference = Writer(plain, chunk_size=CHUNK_SIZE, compression=COMPRESSION, index_types=WRITER_INDEXES)
    reference.start(profile="", library="heli-sitl recorder")
    ours = new_writer(compact)
    assert isinstance(ours._Writer__chunk_indices, CompactChunkIndexes)  # else the growth is back
    for w in (reference, ours):
        write_chunks(w, 40)
        w.finish()
    assert compact.getvalue() == plain.getvalue()
    compact.seek(0)
    summary = make_reader(compact).get_summary()
    assert len(summary.chunk_indexes) == 40 and all(len(c.message_index_offsets) == 20 for c in summary.chunk_indexes)


def test_a_recording_holds_no_python_objects_per_chunk(tmp_path):
    sink = McapSink(tmp_path / "long.mcap", {"scenario": "hover"})
    sim = FrameEncoder(1, 220)
    t = 0

    def chunks(n: int) -> None:
        nonlocal t
        for _ in range(n):
            for _ in range(50):
                t += 4000
                sink.write("heli/r/1/220/mav/ODOMETRY", sim.pack(odometry(t)), t * 1000)
            sink.writer.flush()  # a chunk, as once per wall second

    chunks(50)
    before = sys.getallocatedblocks()
    chunks(1000)
    grown = sys.getallocatedblocks() - before
    assert grown < 1000, f"{grown} Python objects more after 1000 chunks"  # was ~50 a chunk (mcap's ChunkIndex)
    sink.finish()
    with open(tmp_path / "long.mcap", "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) >= 1050
