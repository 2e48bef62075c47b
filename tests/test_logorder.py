"""The log read in time order holds every message: a chunk whose earliest time comes before an earlier chunk's
is read ahead of it, and may use a channel only that earlier chunk defines."""

import json

from mcap.writer import Writer

from helisitl.logs.logread import read_messages


def _write(path, chunk_size: int) -> None:
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size)
        writer.start()
        schema = writer.register_schema("foxglove.Log", "jsonschema", b"{}")
        channel = writer.register_channel("/log", "json", schema)
        for i, t in enumerate((1000, 1000, 1000, 500)):  # two lines at one instant, and one stamped earlier, late
            writer.add_message(channel, log_time=t, publish_time=t, data=json.dumps({"message": f"m{i}"}).encode())
        writer.finish()


def test_a_message_in_a_chunk_read_ahead_of_the_chunk_defining_its_channel_is_kept(tmp_path):
    for chunk_size in (1 << 20, 1):  # one chunk; a chunk per message (the channel only in the first)
        path = tmp_path / f"c{chunk_size}.mcap"
        _write(path, chunk_size)
        in_time = [(t, m["message"]) for _topic, t, m in read_messages(path)]
        assert in_time == [(500, "m3"), (1000, "m0"), (1000, "m1"), (1000, "m2")], chunk_size
        assert [m["message"] for *_, m in read_messages(path, order="file")] == ["m0", "m1", "m2", "m3"]
