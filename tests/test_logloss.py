"""The recorder's loss counts mean what they say: frames that come out of order (the per-name batches of one
sender) are late, not lost, and make no loss event; a jump that really loses frames is one event, however
many frames it lost and however they expire."""

from helisitl.logs.channels import RECORDER_METADATA
from helisitl.logs.logread import read
from helisitl.logs.loss import REORDER_WINDOW, SequenceGaps
from helisitl.logs.sink import McapSink
from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameEncoder

mod = dialect.load()


def heartbeat(k: int):
    return mod.MAVLink_heartbeat_message(6, 8, 0, k, 4, 3)


def batched(frames_by_name: dict[str, list[bytes]], batch: int) -> list[bytes]:
    """The frames as a sender's per-name batches reach the recorder: ``batch`` of one name, then the next."""
    out, names = [], list(frames_by_name)
    for start in range(0, max(len(v) for v in frames_by_name.values()), batch):
        for name in names:
            out += frames_by_name[name][start : start + batch]
    return out


def interleaved_frames(count: int) -> dict[str, list[bytes]]:
    """One sender (one sequence counter) sending two names in turn, as the autopilot does every step."""
    enc = FrameEncoder(1, 1)
    by_name: dict[str, list[bytes]] = {"a": [], "b": []}
    for k in range(count):
        by_name["a" if k % 2 == 0 else "b"].append(enc.pack(heartbeat(k)))
    return by_name


def test_batched_frames_out_of_order_are_late_not_loss_events():
    gaps = SequenceGaps()
    for frame in batched(interleaved_frames(4000), batch=20):
        gaps.note(frame)
    gaps.close()
    assert gaps.lost == {(1, 1): 0}
    assert gaps.events == 0  # it used to count every jump: ~13,000 a 60 s run with nothing lost
    assert gaps.late > 1000  # every batch of "b" comes after the "a" numbers past it


def test_one_jump_that_loses_frames_is_one_event_however_they_expire():
    enc = FrameEncoder(1, 220)
    frames = [enc.pack(heartbeat(k)) for k in range(1000)]
    gaps = SequenceGaps()
    kept = [f for k, f in enumerate(frames) if not (300 <= k < 400 or k in (700, 702))]  # 100 lost, then 2
    for frame in kept[:350]:  # the gap of 100 expires over REORDER_WINDOW frames, in several steps
        gaps.note(frame)
    assert gaps.lost[(1, 220)] < 100 and gaps.events == 1  # partly expired: already one event
    for frame in kept[350:]:
        gaps.note(frame)
    gaps.close()
    assert gaps.lost == {(1, 220): 102} and gaps.events == 3
    assert REORDER_WINDOW < 300


def test_a_late_frame_filling_part_of_a_jump_leaves_the_rest_as_one_event():
    enc = FrameEncoder(1, 220)
    frames = [enc.pack(heartbeat(k)) for k in range(10)]
    gaps = SequenceGaps()
    for k in (0, 1, 5, 3, 6, 7):  # 2..4 skipped, 3 comes late: 2 and 4 never do
        gaps.note(frames[k])
    gaps.close()
    assert gaps.lost == {(1, 220): 2} and gaps.events == 1 and gaps.late == 1


def test_the_finished_log_says_lost_events_and_late_frames(tmp_path):
    path = tmp_path / "run.mcap"
    sink = McapSink(path, {"scenario": "hover"})
    gaps = SequenceGaps()
    for frame in batched(interleaved_frames(400), batch=10):
        gaps.note(frame)
    gaps.close()
    gaps.into(sink.stats)
    sink.finish()
    meta = read(path).metadata[RECORDER_METADATA]
    assert (meta["lost"], meta["loss_events"]) == ("0", "0") and int(meta["late_frames"]) > 100
