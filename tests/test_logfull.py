"""A full or failing disk under the recorder: the recording ends saying where and why, every part before the
failing one is complete, the failing one reads to its last complete chunk and ``heli-log recover`` repairs it;
``heli-sitl run`` fails naming the recorder and its reason, and no other process crashes."""

import subprocess

import pytest
from test_logsplit import DT, source_log  # noqa: F401 - the fixture

from helisitl.logs import logcli
from helisitl.logs.logread import read_messages
from helisitl.logs.parts import FAULTS_ENV, Split, parts_of, set_folder
from helisitl.logs.sink import LogWriteFailed, McapSink


def test_a_full_disk_ends_the_recording_where_it_says(source_log, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.setenv(FAULTS_ENV, "enospc_after=600000")
    sink = McapSink(tmp_path / "full.mcap", {"scenario": "hover", "dt": str(DT)}, split=Split(max_ns=2 * 10**9))
    with pytest.raises(LogWriteFailed) as failed:
        for n, (topic, _t, frame) in enumerate(read_messages(source_log, topics=("/raw/",), order="file")):
            _, _, sysid, compid, name = topic.split("/")
            sink.write(f"heli/run/{sysid}/{compid}/mav/{name}", frame, n, watched=True)
    stats = sink.finish()  # no summary on a full disk, and no exception either
    paths = sink.paths
    assert str(paths[-1]) in str(failed.value) and "No space left on device" in str(failed.value)
    assert stats.write_failed == str(failed.value) and "s of simulated time" in stats.write_failed
    assert len(paths) >= 2 and parts_of(paths[0]) == paths
    assert all(not read_messages(p).truncated for p in paths[1:-1])  # the parts before it: complete
    assert read_messages(paths[-1]).truncated and read_messages(paths[0].parent).truncated
    kept = list(read_messages(paths[0].parent, order="file"))
    assert kept and len(kept) < stats.frames + stats.json + 1
    monkeypatch.delenv(FAULTS_ENV)
    assert logcli.main(["recover", str(paths[0].parent)]) == 0
    repaired = parts_of(set_folder(tmp_path / "full.recovered.mcap"))
    assert len(repaired) == len(paths) and not any(read_messages(p).truncated for p in repaired)
    assert list(read_messages(repaired[0].parent, order="file")) == kept


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_heli_sitl_run_fails_naming_the_full_disk(tmp_path, hover_run):
    log = tmp_path / "full.mcap"
    proc = hover_run(120, log, "--log-split", "5s", env={FAULTS_ENV: "enospc_after=2500000"})
    _out, err = proc.communicate(timeout=540)
    assert proc.returncode != 0
    assert "recorder exited with status 5: it could not write the log" in err, err[-3000:]
    assert "No space left on device" in err and "Traceback" not in err, err[-3000:]
    paths = parts_of(set_folder(log))
    assert len(paths) >= 3 and all(not read_messages(p).truncated for p in paths[1:-1])
    assert list(read_messages(paths[0].parent, order="file"))  # readable to the failure


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_real_full_tmpfs(tmp_path, hover_run):
    """The same on a 3 MB tmpfs (needs the right to mount: root; skipped otherwise)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        proc = hover_run(120, disk / "real.mcap", "--log-split", "5s")
        _out, err = proc.communicate(timeout=540)
        assert proc.returncode != 0 and "recorder exited with status 5" in err, err[-3000:]
        assert f"writing {disk}/real/real." in err and "No space left on device" in err
        paths = parts_of(disk / "real")
        assert len(paths) >= 3 and all(not read_messages(p).truncated for p in paths[1:-1])
        assert logcli.main(["recover", str(disk / "real"), "--out", str(tmp_path / "kept")]) == 0
        assert not read_messages(tmp_path / "kept").truncated
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_heli_sitl_run_on_log_error_continue_flies_on_without_a_log(tmp_path, hover_run):
    log = tmp_path / "full.mcap"
    full = {FAULTS_ENV: "enospc_after=2500000"}
    proc = hover_run(60, log, "--log-split", "5s", "--on-log-error", "continue", env=full)
    out, err = proc.communicate(timeout=540)
    assert proc.returncode == 0, err[-3000:]
    assert "No space left on device" in err and "Traceback" not in err, err[-3000:]
    line = next((ln for ln in out.splitlines() if ln.startswith("log: ")), "")
    assert "the log stopped at " in line and "s of simulated time: the recorder could not write it" in line, out
    assert "the run flew its 60 s on without it, no metrics" in line, line
    stopped_at = float(line.split("the log stopped at ")[1].split()[0])
    assert 0 < stopped_at < 60  # where it stopped, well before the end the run reached
    paths = parts_of(set_folder(log))
    assert len(paths) >= 3 and all(not read_messages(p).truncated for p in paths[1:-1])
    assert read_messages(paths[-1]).truncated  # the failed part, to its last chunk: heli-log recover repairs it
