"""The recorder: every frame of a run into MCAP, readable, and recoverable after SIGKILL."""

import json
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from helisitl.logs import logcli
from helisitl.logs.recorder import RECORDER_METADATA, RUN_METADATA, McapSink, read_log, recover, start_recorder
from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameDecoder, FrameEncoder
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()
REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(90)


def step_messages(k: int, rng: random.Random) -> list:
    """The lockstep mix of one 1 ms step, with values that differ from step to step."""
    t = k * 1000
    v = [rng.uniform(-50, 50) for _ in range(60)]
    nan = float("nan")
    return [
        mod.MAVLink_odometry_message(
            t,
            1,
            8,
            v[0],
            v[1],
            v[2],
            v[3:7],
            v[7],
            v[8],
            v[9],
            v[10],
            v[11],
            v[12],
            [nan] + [0.0] * 20,
            [nan] + [0.0] * 20,
            0,
            0,
            0,
        ),
        mod.MAVLink_hil_actuator_controls_message(t, [x / 50 for x in v[13:29]], 1, 1),
        mod.MAVLink_heli_ctrl_pos_message(t, *[v[i : i + 3] for i in range(0, 42, 3)], v[42]),
        mod.MAVLink_heli_ctrl_att_message(t, *[v[i : i + 3] for i in range(15, 60, 3)]),
    ]


def start_recorder_process(rid: str, port: int, out: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [
        sys.executable,
        "-m",
        "helisitl.logs.logcli",
        "record",
        "--run-id",
        rid,
        "--out",
        str(out),
        "--connect",
        f"tcp/127.0.0.1:{port}",
        *extra,
    ]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def publish_steps(bus: Bus, steps: range, seed: int = 0) -> dict[str, list[bytes]]:
    rng = random.Random(seed)
    sent = defaultdict(list)
    for k in steps:
        for msg in step_messages(k, rng):
            sent[msg.get_type()].append(bus.publish(msg))
    return sent


def wait_until_on_disk(path: Path, frames: int, timeout: float = 30.0) -> None:
    """The recorder flushes at least once a second: wait until the file holds ``frames``."""
    deadline = time.monotonic() + timeout
    while sum(1 for _ in read_log(path, topics=("/raw/",), order="file")) < frames:
        assert time.monotonic() < deadline, "the recorder never flushed"
        time.sleep(0.1)


def same_values_fields(a: dict) -> list[str]:
    """The fields of a JSON twin, those moved to _nonfinite included."""
    return [k for k in a if k != "_nonfinite"] + [e.partition("=")[0] for e in a.get("_nonfinite", [])]


def same_values(a: dict, b) -> bool:
    a = dict(a)
    for entry in a.pop("_nonfinite", []):  # NaN and infinity are moved there (helisitl.protocol.jsonform)
        name, _, text = entry.partition("=")
        a[name] = json.loads(text)
    for name in b.get_fieldnames():
        x, y = a[name], getattr(b, name)
        if isinstance(y, float) or (isinstance(y, list) and y and isinstance(y[0], float)):
            x = np.array([np.nan if e is None else e for e in np.atleast_1d(x)], dtype=np.float32)
            if not np.array_equal(x, np.atleast_1d(np.float32(y)), equal_nan=True):
                return False
        elif x != y:
            return False
    return True


def test_recorder_process_keeps_every_frame_with_the_same_values(tmp_path):
    rid, port, out = f"rec-{uuid.uuid4().hex[:8]}", free_tcp_port(), tmp_path / "run.mcap"
    with Bus(rid, 1, 220, "sim", BusConfig.hub(port)) as bus:  # the simulator's component: the clock
        proc = start_recorder_process(rid, port, out, "--meta", "scenario=hover", "--meta", "seed=7")
        try:
            assert bus.wait_for_peer("recorder", timeout=30) is not None, proc.stderr
            sent = publish_steps(bus, range(500))
            bus.log("climbing", time_usec=250_000)
            heartbeat = bus.publish(mod.MAVLink_heartbeat_message(4, 8, 0, 0, 3, 3))  # no time field
            wait_until_on_disk(out, 2001)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0, proc.stderr.read()
        finally:
            proc.kill()

    with open(out, "rb") as f:  # mcap's seeking reader: the file is finished and indexed
        reader = make_reader(f)
        summary = reader.get_summary()
        twins = 4 * 25 + 1  # per-step messages: JSON at 50 Hz of simulated time, every 20th step; the heartbeat: all
        assert summary is not None and summary.statistics.message_count == 2001 + twins + 1
        raw, decoded, times = defaultdict(list), defaultdict(list), defaultdict(list)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            kind, name = channel.topic.split("/")[1], channel.topic.rsplit("/", 1)[1]
            if kind == "raw":
                assert channel.message_encoding == "mavlink2" and channel.schema_id == 0
                raw[name].append(message.data)
                times[name].append(message.log_time)
            elif kind == "mav":
                assert schema.name == f"mavlink.{name}" and schema.encoding == "jsonschema"
                props, data = json.loads(schema.data)["properties"], json.loads(message.data)
                assert set(props) - {"_nonfinite"} == set(same_values_fields(data))
                decoded[name].append(json.loads(message.data))
            else:
                assert channel.topic == "/log/sim"
                entry = json.loads(message.data)
                assert entry["message"] == "climbing" and entry["timestamp"] == {"sec": 0, "nsec": 250_000_000}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}

    for name, frames in sent.items():
        assert raw[name] == frames, f"every {name} frame, byte for byte, in order"
        assert times[name] == [k * 1_000_000 for k in range(500)], "log_time is the simulated time"
        decoder = FrameDecoder()
        assert all(same_values(d, decoder.decode(f)) for d, f in zip(decoded[name], frames[::20], strict=True))
    assert raw["HEARTBEAT"] == [heartbeat]
    assert times["HEARTBEAT"] == [499 * 1_000_000], "no time field: the last simulated time seen"
    assert meta[RUN_METADATA]["scenario"] == "hover" and meta[RUN_METADATA]["seed"] == "7"
    assert meta[RECORDER_METADATA]["frames"] == "2001" and meta[RECORDER_METADATA]["rx.bad_crc"] == "0"
    assert meta[RECORDER_METADATA]["json"] == str(twins) and meta[RECORDER_METADATA]["json_rate_hz.ODOMETRY"] == "50"
    log = read_log(out)
    assert not log.truncated and sum(1 for _ in log) == 2001 + twins + 1


def test_a_recorder_killed_with_sigkill_loses_nothing_flushed_and_recover_restores_it(tmp_path):
    rid, port, out = f"kill-{uuid.uuid4().hex[:8]}", free_tcp_port(), tmp_path / "killed.mcap"
    with Bus(rid, 1, 1, "sim", BusConfig.hub(port)) as bus:
        proc = start_recorder_process(rid, port, out, "--meta", "scenario=paper")
        try:
            assert bus.wait_for_peer("recorder", timeout=30) is not None
            sent = publish_steps(bus, range(300))
            wait_until_on_disk(out, sum(len(v) for v in sent.values()))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            proc.kill()

    with open(out, "rb") as f, pytest.raises(McapError):  # no footer: the seeking reader gives up
        list(make_reader(f).iter_messages())
    log = read_log(out)
    assert log.truncated
    assert log.metadata[RUN_METADATA]["scenario"] == "paper", "metadata was flushed first"

    fixed = tmp_path / "fixed.mcap"
    assert logcli.main(["recover", str(out), "--out", str(fixed)]) == 0
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        raw = defaultdict(list)
        for _schema, channel, message in reader.iter_messages():
            if channel.topic.startswith("/raw/"):
                raw[channel.topic.rsplit("/", 1)[1]].append(message.data)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    for name, frames in sent.items():
        assert raw[name] == frames, name
    assert meta[RUN_METADATA]["scenario"] == "paper"
    assert not read_log(fixed).truncated


def test_log_time_follows_simulated_time_and_bad_frames_are_kept_aside(tmp_path):
    rid, out = f"thr-{uuid.uuid4().hex[:8]}", tmp_path / "thread.mcap"
    enc = FrameEncoder(3, 1)
    with Bus(rid, 1, 1, "ap", BusConfig(listen=())) as bus:
        rec = start_recorder(bus, out, metadata={"seed": 1})  # in this process, on this bus
        hb = mod.MAVLink_heartbeat_message(4, 8, 0, 0, 3, 3)
        sim = FrameEncoder(1, 220)  # the simulator's frames carry the clock

        def sim_truth(t_us):
            msg = mod.MAVLink_heli_sim_truth_message(t_us, [1, 2, 3], [0] * 3, [0] * 3, [0] * 3)
            bus.publish_frame("HELI_SIM_TRUTH", sim.pack(msg), sysid=1, compid=220)

        bus.publish(hb)  # before any simulated time: log_time 0
        sim_truth(5000)
        bus.publish(hb)
        bus.log("stamped", time_usec=7000)
        bus.log("unstamped")
        log_pub = bus.session.declare_publisher(f"heli/{rid}/log/junk")
        log_pub.put(b"[" * 100_000)  # not a log record: kept as text, never a crash
        bad = bytearray(enc.pack(hb))
        bad[-1] ^= 0xFF
        bus.publish_frame("HEARTBEAT", bytes(bad), sysid=3, compid=1)
        bus.session.put(f"heli/{rid}/something/else", b"?")
        sim_truth(6000)
        deadline = time.monotonic() + 10
        while rec.recorder.stats.frames < 4:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        stats = rec.stop()
    assert stats.frames == 4 and stats.logs == 3 and stats.other == 1 and stats.counters.bad_crc == 1
    records = list(read_log(out, order="file"))
    by_topic = defaultdict(list)
    for topic, t, data in records:
        by_topic[topic].append((t, data))
    assert [t for t, _ in by_topic["/raw/1/1/HEARTBEAT"]] == [0, 5_000_000]
    assert [t for t, _ in by_topic["/raw/1/220/HELI_SIM_TRUTH"]] == [5_000_000, 6_000_000]
    assert by_topic["/mav/1/220/HELI_SIM_TRUTH"][0][1]["d1"] == [1, 2, 3]
    # the unstamped line would be at the clock (5 ms), but log time never goes backwards on a channel
    assert [(t, d["message"]) for t, d in by_topic["/log/ap"]] == [(7_000_000, "stamped"), (7_000_000, "unstamped")]
    assert by_topic["/bad/3/1/HEARTBEAT"] == [(5_000_000, bytes(bad))]
    assert by_topic["/log/junk"][0][1]["message"] == "[" * 100_000
    assert [t for _, t, _ in read_log(out)] == sorted(t for _, t, _ in records), "log_time order by default"
    assert read_log(out).metadata[RUN_METADATA] == {"seed": "1"}
    # recovering a complete file changes nothing that matters
    result = recover(out, tmp_path / "again.mcap")
    assert not result.truncated and result.messages == len(records)
    assert sorted(map(repr, read_log(tmp_path / "again.mcap"))) == sorted(map(repr, read_log(out)))


def test_the_recorder_finishes_its_file_when_the_watched_process_leaves(tmp_path):
    rid, port, out = f"gone-{uuid.uuid4().hex[:8]}", free_tcp_port(), tmp_path / "orphan.mcap"
    with Bus(rid, 250, 1, "launcher", BusConfig.hub(port)) as launcher:
        proc = start_recorder_process(rid, port, out, "--stop-when-gone", "launcher")
        try:
            assert launcher.wait_for_peer("recorder", timeout=30) is not None
            launcher.publish(mod.MAVLink_heartbeat_message(4, 8, 0, 0, 3, 3))
            wait_until_on_disk(out, 1)
        except BaseException:
            proc.kill()
            raise
    # the launcher is gone (as if it had crashed): the recorder closes the log by itself
    try:
        assert proc.wait(30) == 0, proc.stderr.read()
    finally:
        proc.kill()
    log = read_log(out)
    assert not log.truncated
    assert sorted(topic for topic, _, _ in log) == ["/mav/250/1/HEARTBEAT", "/raw/250/1/HEARTBEAT"]


# -- hostile samples and the loss count (the 100k bus burst of test_hostile_flight) ---------------
def _beat(enc: FrameEncoder) -> bytes:
    return enc.pack(mod.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))


def test_a_sample_not_made_of_whole_frames_is_one_bad_frame_and_logs_nothing_for_its_sender(tmp_path):
    from helisitl.logs.recorder import McapSink, sample_frames

    enc = FrameEncoder(1, 1)
    good, other = _beat(enc), _beat(enc)
    assert sample_frames(good + other) == [good, other]  # a log batch: whole frames back to back
    assert sample_frames(good + b"\x07junk") == [good + b"\x07junk"]  # a good frame with junk after it: one
    sink = McapSink(tmp_path / "junk.mcap")
    sink.write("heli/r/1/1/mav/HEARTBEAT", good + b"\x07junk", 0)  # main logged the HEARTBEAT as the autopilot's
    sink.write("heli/r/1/1/mav/HEARTBEAT", good + other, 0)
    stats = sink.finish()
    assert stats.frames == 2 and stats.counters.bad_length == 1 and stats.counters.dropped == 1
    beats = list(read_log(tmp_path / "junk.mcap", topics=lambda t: t == "/raw/1/1/HEARTBEAT"))
    assert len(beats) == 2


def test_only_good_frames_of_the_keys_own_sender_count_for_loss(tmp_path):
    """The sink splits and validates each sample once and hands the recorder's loss counts the good frames
    whose header ids are those the key names (a 100k hostile burst faked a loss of 241056 frames)."""
    sink = McapSink(tmp_path / "loss.mcap")
    noted = []
    sink.on_sender_frame = lambda frame, source: noted.append((frame, source.name))
    enc, stranger = FrameEncoder(1, 220), FrameEncoder(1, 220)
    frame, other = _beat(enc), _beat(enc)
    flipped = bytearray(frame)
    flipped[4] ^= 0x40  # the sequence number: a broken frame's number or stamp tells nothing
    sink.write("heli/r/1/220/mav/HEARTBEAT", frame + other, 0, watched=True)  # a batch: both count
    sink.write("heli/r/254/1/mav/HEARTBEAT", _beat(stranger), 0, watched=True)  # claims 1/220 elsewhere
    sink.write("heli/r/1/220/mav/HEARTBEAT", bytes(flipped), 0, watched=True)
    for ids in ("x/220", "\u00b2/220", "1" * 5000 + "/220", "1/256"):  # not ids (int("\u00b2") raises)
        sink.write(f"heli/r/{ids}/mav/HEARTBEAT", frame, 0, watched=True)
    sink.write("heli/r/1/220/mav/HEARTBEAT", _beat(enc), 0)  # relayed: logged, not counted
    stats = sink.finish()
    assert noted == [(frame, "HEARTBEAT"), (other, "HEARTBEAT")]
    assert stats.frames == 8 and stats.write_errors == 0


def test_a_log_batch_goes_out_before_its_sender_is_64_numbers_past_it():
    from helisitl.transport.bus import BATCH_MAX_SEQ, FrameBatcher

    sent = []
    batch = FrameBatcher(sent.append, span_us=10**9, max_frames=10**6)
    enc = FrameEncoder(1, 1)
    batch.add(_beat(enc), 0)
    for _ in range(BATCH_MAX_SEQ - 1):
        batch.bound(_beat(enc)[4])  # replies sent elsewhere (a parameter dump): the batch waits ...
    assert not sent
    batch.bound(_beat(enc)[4])  # ... until it would lie BATCH_MAX_SEQ numbers behind: the recorder's
    assert len(sent) == 1  # 8-bit count read 128 or more as a gap (main: "lost 109694 frames")
    batch.add(_beat(enc), 0)
    for _ in range(BATCH_MAX_SEQ - 1):
        _beat(enc)
    batch.add(_beat(enc), 0)  # its own frames that far apart: out too
    assert len(sent) == 2


# -- the one reader: messages in the order of mcap's own reader, whole channels agreeing with them ------------
def _overlapping_chunks(path: Path) -> list[tuple[str, int, bytes]]:
    """A file of small chunks whose time spans overlap (two channels written out of step, equal stamps
    included), and the (topic, log time, data) written, in file order."""
    from mcap.writer import Writer

    written, rng = [], random.Random(7)
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=600)
        writer.start()
        ids = [writer.register_channel(topic, "mavlink2", 0) for topic in ("/raw/1/1/A", "/raw/1/2/B")]
        for k in range(400):
            channel = k % 2
            t = (k // 2) * 1000 + (0 if channel else rng.choice((0, 500, -3000)))  # B lags A now and then
            data = bytes([k % 256]) * 20
            writer.add_message(ids[channel], log_time=max(t, 0), data=data, publish_time=0)
            written.append((("/raw/1/1/A", "/raw/1/2/B")[channel], max(t, 0), data))
        writer.finish()
    return written


def test_the_reader_yields_log_time_order_as_mcaps_own_reader_and_file_order_as_written(tmp_path):
    path = tmp_path / "overlap.mcap"
    written = _overlapping_chunks(path)
    with open(path, "rb") as f:
        theirs = [(c.topic, m.log_time, bytes(m.data)) for _s, c, m in make_reader(f).iter_messages()]
    ours = list(read_log(path))
    assert ours == theirs and ours == sorted(written, key=lambda r: r[1])  # ties stay in file order
    assert list(read_log(path, order="file")) == written
    assert [r for r in ours if r[0].endswith("/B")] == list(read_log(path, topics=("/raw/1/2/",)))
    assert not read_log(path).truncated


def test_the_reader_reads_a_cut_file_up_to_its_last_chunk_and_a_file_being_created_as_empty(tmp_path):
    from helisitl.logs import logread

    whole = tmp_path / "whole.mcap"
    written = _overlapping_chunks(whole)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    reader = read_log(cut, order="file")
    messages = list(reader)
    assert reader.truncated and 0 < len(messages) < len(written) and messages == written[: len(messages)]
    scanned = logread.read(cut)  # the whole-channel view of the same file holds the same messages
    assert scanned.truncated and sum(c.count for c in scanned.channels.values()) == len(messages)
    assert sorted(messages, key=lambda r: r[1]) == list(read_log(cut))
    for start in (b"", b"\x89MC"):  # the recorder has not written its magic yet
        cut.write_bytes(start)
        empty = read_log(cut)
        assert list(empty) == [] and empty.truncated and empty.metadata == {}
    with pytest.raises(FileNotFoundError):
        list(read_log(tmp_path / "not-yet.mcap"))
    with pytest.raises(logread.LogError, match="not an MCAP file"):
        logread.read(cut)
