"""Split logs: a run's frames through the recorder's sink as a set of parts read back as the one log they make
(metrics bit for bit, every message on every channel in order), each part a valid MCAP with its schemas and the
run's metadata, cut where the simulator's state of a new control step begins; and a live split run."""

import json
import os
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from helisitl.logs.channels import RECORDER_METADATA, RUN_METADATA
from helisitl.logs.logread import read_messages
from helisitl.logs.logscore import score
from helisitl.logs.parts import PART_METADATA, Split, parse_split, part_path, parts_of, set_folder
from helisitl.logs.sink import McapSink
from helisitl.protocol.constants import SIM_COMPID

THRUST, TORQUE, DT = 40000.0, 20000.0, 0.004
ODOMETRY_TOPIC = f"/raw/1/{SIM_COMPID}/ODOMETRY"


@pytest.fixture(scope="module")
def source_log(tmp_path_factory):
    """An 8 s hover written as the recorder lays a log out (the in-process writer)."""
    from helisitl.logs.logwrite import write_runlog
    from helisitl.run import inprocess, scenario

    sc = scenario.load("hover")
    path = tmp_path_factory.mktemp("src") / "hover.mcap"
    write_runlog(inprocess.run(sc, duration=8.0), path, {"scenario": "hover", "dt": str(DT)}, THRUST, TORQUE)
    return path


def replay(src, dst, split=None):
    """The raw frames of ``src`` through a McapSink, in the order they were written (one bus sample each)."""
    sink = McapSink(dst, {"scenario": "hover", "dt": str(DT)}, split=split)
    for n, (topic, _t, frame) in enumerate(read_messages(src, topics=("/raw/",), order="file")):
        _, _, sysid, compid, name = topic.split("/")
        sink.write(f"heli/run/{sysid}/{compid}/mav/{name}", frame, 1_000_000 + n, watched=True)
    stats = sink.finish()
    return stats, sink.paths


@pytest.mark.parametrize("split", [Split(max_ns=2 * 10**9), Split(max_bytes=200_000)], ids=["2s", "200kB"])
def test_split_set_reads_as_the_unsplit_log(source_log, tmp_path, split):
    _stats, (whole,) = replay(source_log, tmp_path / "whole.mcap")
    stats, paths = replay(source_log, tmp_path / "split.mcap", split)
    assert len(paths) >= 3 and paths == [part_path(tmp_path / "split.mcap", i) for i in range(len(paths))]
    assert parts_of(set_folder(tmp_path / "split.mcap")) == paths == parts_of(paths[0])
    # the metrics from the parts, the folder or the first part named, equal the unsplit log's bit for bit
    expected = score(whole, THRUST, TORQUE, DT)
    assert json.dumps(score(paths[0].parent, THRUST, TORQUE, DT)) == json.dumps(expected)
    assert json.dumps(score(paths[0], THRUST, TORQUE, DT)) == json.dumps(expected)
    # message by message: the same messages, in the same order, in either order of reading
    for order in ("file", "log_time"):
        assert list(read_messages(paths[0].parent, order=order)) == list(read_messages(whole, order=order))
    reader = read_messages(paths[0])
    assert not reader.truncated and reader.metadata[RECORDER_METADATA]["parts"] == str(len(paths))


def test_every_part_is_a_valid_log_cut_at_a_control_frame(source_log, tmp_path):
    _stats, paths = replay(source_log, tmp_path / "split.mcap", Split(max_ns=3 * 10**9))
    last_state = -1
    for index, path in enumerate(paths):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            messages = list(reader.iter_messages())
        assert summary is not None and summary.schemas, path  # indexed, with the JSON schemas of its channels
        assert {c.topic for c in summary.channels.values()} >= {ODOMETRY_TOPIC}
        assert metadata[RUN_METADATA]["scenario"] == "hover"
        assert metadata[PART_METADATA]["index"] == str(index)
        assert (RECORDER_METADATA in metadata) == (index == len(paths) - 1)
        raw = [(ch.topic, m.log_time) for _s, ch, m in messages if ch.topic.startswith("/raw/")]
        if index > 0:  # the part opens with the simulator's state of a step the part before did not have
            first = next(t for topic, t in raw if topic == ODOMETRY_TOPIC)
            assert int(metadata[PART_METADATA]["start_ns"]) == first > last_state
            assert raw[0] == (ODOMETRY_TOPIC, first)
        last_state = max(t for topic, t in raw if topic == ODOMETRY_TOPIC)


def test_parse_split_refuses_what_is_not_a_size_or_a_duration():
    assert parse_split("200MB") == Split(max_bytes=200_000_000)
    assert parse_split("600s") == Split(max_ns=600 * 10**9)
    for bad in ("200", "0s", "-5MB", "10 parsecs", ""):
        with pytest.raises(ValueError, match="SIZE_MB"):
            parse_split(bad)


def test_heli_log_record_refuses_a_bad_split(tmp_path):
    done = subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", "record", "--run-id", "x", "--out",
                           str(tmp_path / "x.mcap"), "--split", "10 parsecs"], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 2 and "--split" in done.stderr and not (tmp_path / "x").exists()


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_live_split_run_scores_as_the_unsplit_run(tmp_path):
    def fly(*extra):
        out = tmp_path / f"m{len(extra)}.json"
        done = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration",
                               "30", "--metrics-json", str(out), *extra], capture_output=True, text=True,
                              timeout=420, env=dict(os.environ, TMPDIR=str(tmp_path)))  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return json.loads(out.read_text()), done.stdout

    split_log = tmp_path / "split.mcap"
    split_metrics, stdout = fly("--log", str(split_log), "--log-split", "4s")
    unsplit_metrics, _ = fly("--log", str(tmp_path / "whole.mcap"))
    paths = parts_of(set_folder(split_log))
    assert len(paths) >= 7 and f"log: {set_folder(split_log)}" in stdout
    assert json.dumps(split_metrics) == json.dumps(unsplit_metrics)  # a lockstep run is the same run
    # heli-log takes the folder as the log
    done = subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", "metrics", "--json", str(paths[0].parent)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0 and json.loads(done.stdout)["X"] == unsplit_metrics["X"], done.stderr


def test_heli_log_info_and_recover_take_the_set(source_log, tmp_path):
    from helisitl.logs import logcli

    _stats, paths = replay(source_log, tmp_path / "split.mcap", Split(max_ns=3 * 10**9))
    last = paths[-1]
    last.write_bytes(last.read_bytes()[: last.stat().st_size * 2 // 3])  # a killed recorder: the last part cut
    assert read_messages(paths[0].parent).truncated
    done = subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", "info", str(paths[0].parent)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0 and f"in {len(paths)} parts, TRUNCATED" in done.stdout, done.stdout + done.stderr
    assert logcli.main(["recover", str(paths[0])]) == 0
    repaired = parts_of(paths[0].parent.with_name("split.recovered"))
    assert len(repaired) == len(paths) and not read_messages(repaired[0]).truncated
    kept = list(read_messages(repaired[0].parent, order="file"))
    assert 0 < len(kept) < len(list(read_messages(source_log, order="file"))) * 2  # raw + twins, cut short
    assert kept[: len(kept) // 2] == list(read_messages(paths[0].parent, order="file"))[: len(kept) // 2]


def test_runs_over_an_hour_are_split_by_default_unless_none():
    from helisitl.run.launcher import LONG_RUN_SPLIT, log_split_for

    assert log_split_for(3600.0, None) is None and log_split_for(3600.5, None) == LONG_RUN_SPLIT
    assert log_split_for(7200.0, "none") is None and log_split_for(60.0, "5s") == "5s"
    assert parse_split(LONG_RUN_SPLIT) == Split(max_ns=1800 * 10**9)
