"""What the recorder holds: its per-frame path keeps nothing once a chunk is on disk, and its stats say how deep
a backlog of the subscription went (``backlog_max``) and what the process's memory peaked at."""

import tracemalloc

from helisitl.logs.channels import RECORDER_METADATA
from helisitl.logs.logread import LogReader
from helisitl.logs.recorder import DRAIN_LIMIT, Recorder
from helisitl.logs.sink import McapSink
from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameEncoder

mod = dialect.load()
SIM, AP = FrameEncoder(1, 220), FrameEncoder(1, 1)


def odometry(t_us: int):
    return mod.MAVLink_odometry_message(t_us, 1, 2, 0, 0, -10, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)


def step_samples(k: int) -> list[tuple[str, bytes]]:
    """One control step as the bus carries it: the simulator's state, the autopilot's answer batched."""
    t = k * 4000
    answer = AP.pack(mod.MAVLink_hil_actuator_controls_message(t, [0.1 * (k % 7)] * 16, 1, 1)) + AP.pack(
        mod.MAVLink_heli_ctrl_att_message(t, *[[0.01 * (k % 5)] * 3] * 15)
    )
    return [("heli/r/1/220/mav/ODOMETRY", SIM.pack(odometry(t))), ("heli/r/1/1/mav/HIL_ACTUATOR_CONTROLS", answer)]


def write_steps(sink: McapSink, steps: range) -> None:
    for k in steps:
        for key, payload in step_samples(k):
            sink.write(key, payload, k, True)
        if k % 250 == 249:
            sink.writer.flush()  # a chunk, as the recorder's flush once per wall second


def test_the_per_frame_path_keeps_nothing_once_its_chunk_is_on_disk(tmp_path):
    sink = McapSink(tmp_path / "cost.mcap", {"scenario": "paper"})
    write_steps(sink, range(2000))  # warm: channels, layouts, JSON schemas, the first chunks
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    write_steps(sink, range(2000, 12000))  # 30,000 frames, 40 chunks
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    sink.finish()
    assert sink.stats.frames == 36000 and sink.stats.write_errors == 0
    assert grown < 32 << 10, grown  # chunk indexes: ~100 bytes a chunk; a frame kept would be 100 bytes each


class FakeSubscription:
    """Samples queued in bursts, drained as zenoh's FIFO gives them: at most ``limit`` at a time."""

    def __init__(self, bursts):
        self.bursts, self.queue = list(bursts), []

    def drain_raw(self, limit, *, relayed=False):
        if not self.queue and self.bursts:
            self.queue = self.bursts.pop(0)
        out, self.queue = self.queue[:limit], self.queue[limit:]
        return [(key, payload, False) for key, payload in out]

    def close(self):
        pass


class FakeBus:
    run_id = "r"

    def __init__(self, subscription):
        self.subscription = subscription

    def subscribe_frames(self, *args, **kwargs):
        return self.subscription


def test_the_deepest_backlog_is_in_the_stats_and_every_sample_is_written(tmp_path):
    backlog = [s for k in range(3000) for s in step_samples(k)]  # 6000 samples waiting at once
    later = [[s for s in step_samples(k)] for k in range(3000, 3010)]  # then two at a time
    assert len(backlog) > DRAIN_LIMIT
    subscription = FakeSubscription([backlog, *later])
    recorder = Recorder(FakeBus(subscription), tmp_path / "backlog.mcap", {"scenario": "paper"})
    while subscription.bursts or subscription.queue:
        recorder._drain()
    recorder.stop()
    stats = recorder.run()
    assert stats.backlog_max == 6000
    assert stats.frames == 3010 * 3 and stats.rss_peak_mb > 0
    meta = LogReader(tmp_path / "backlog.mcap").metadata[RECORDER_METADATA]
    assert meta["backlog_max"] == "6000" and float(meta["rss_peak_mb"]) > 0
