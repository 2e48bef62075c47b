"""Hostile conditions, supervision and loss: no silent loss, the launcher reports a dead or stalled
child within a second or two and names it, nothing outlives it, no metrics from an incomplete log.

Each test names the finding it covers; the detection times are printed (``pytest -s``)."""

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from test_launcher import children_of, gone, start_run, wait_for_flight

from helisitl.logs.recorder import RECORDER_METADATA, McapSink, read_log
from helisitl.protocol import dialect
from helisitl.protocol.frames import FastReader, FrameEncoder, LinkCounters
from helisitl.run import launcher
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()
REPO = Path(__file__).resolve().parents[1]


def odometry(t_us: int):
    return mod.MAVLink_odometry_message(t_us, 1, 2, 0, 0, -10, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)


# -- finding 4: the recorder counts what it lost; the launcher fails a run with an incomplete log --


def test_sequence_gaps_count_the_frames_missing_from_each_source():
    from helisitl.logs.recorder import SequenceGaps  # (new: main counted nothing)

    sim, pilot = FrameEncoder(1, 220), FrameEncoder(1, 1)
    gaps = SequenceGaps()
    frames = [sim.pack(odometry(k)) for k in range(600)]
    for k, frame in enumerate(frames):
        if not 100 <= k < 400:  # 300 frames never arrive: 300 mod 256 = 44 is what 8 bits can tell
            gaps.note(frame)
    a, b, c = (pilot.pack(mod.MAVLink_heartbeat_message(6, 8, 0, k, 4, 3)) for k in range(3))
    for frame in (a, c, b):  # a late frame is not a loss
        gaps.note(frame)
    gaps.note(b'{"level": 2}')  # a log record is no frame
    assert gaps.lost == {(1, 220): 44, (1, 1): 0} and gaps.events == 1 and gaps.late == 1  # b: late, not lost


def _sink_log(path: Path, end_us: int, *, lost: int = 0, finish: bool = True) -> Path:
    sink = McapSink(path, {"scenario": "hover"})
    enc = FrameEncoder(1, 220)
    for t in range(0, end_us + 1, 10_000):
        sink.write("heli/r/1/220/mav/ODOMETRY", enc.pack(odometry(t)), t * 1000)
    if lost:
        sink.stats.lost, sink.stats.lost_by_source = lost, {"1/220": lost}
    if finish:
        sink.finish()
    else:
        sink.writer.flush()  # what a SIGKILL leaves: flushed chunks, no summary
    return path


def test_metrics_are_never_taken_from_an_incomplete_log(tmp_path):
    launcher.check_log(_sink_log(tmp_path / "ok.mcap", 12_000_000), 12.0, 0)  # complete: fine
    cases = {
        "short.mcap": (dict(end_us=4_350_000), 0, "ends at 4.35 s of simulated time, the run flew 12 s"),
        "lossy.mcap": (dict(end_us=12_000_000, lost=75), 0, "the recorder lost at least 75 frames of the vehicle"),
        "killed.mcap": (dict(end_us=12_000_000, finish=False), -9, "exited with status -9"),
    }
    for name, (kw, status, why) in cases.items():
        with pytest.raises(launcher.ChildFailed, match="incomplete") as err:
            launcher.check_log(_sink_log(tmp_path / name, **kw), 12.0, status)
        assert why in str(err.value), err.value
    with pytest.raises(launcher.ChildFailed, match="no summary"):
        launcher.check_log(tmp_path / "killed.mcap", 12.0, None)


def _recorder_process(rid: str, port: int, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "helisitl.logs.logcli", "record", "--run-id", rid,
         *BusConfig.member(port).to_args(), "--out", str(out), "--meta", "dt=0.001"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


# rerun once: its assertion is a wall-clock bound (the longest put() under 1 s) on a shared 2-core machine
@pytest.mark.flaky(reruns=1)
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_stopped_recorder_never_blocks_the_publisher_and_its_loss_is_in_the_log(tmp_path):
    rid, port, out = f"stall-{uuid.uuid4().hex[:8]}", free_tcp_port(), tmp_path / "stalled.mcap"
    with Bus(rid, 1, 220, "sim", BusConfig.hub(port)) as bus:
        proc = _recorder_process(rid, port, out)
        try:
            assert bus.wait_for_peer("recorder", timeout=60) is not None
            put, pack = bus.frame_publisher("ODOMETRY"), bus.packer("ODOMETRY")
            values = list(FastReader("ODOMETRY", LinkCounters()).read(FrameEncoder(1, 220).pack(odometry(0))))

            def frame_of(t_us):  # time_usec leads the wire order (the widest field)
                values[0] = t_us
                return pack(values)

            sent, worst, slow = 0, 0.0, 0
            for t in range(1000):
                put(frame_of(t * 1000))
                sent += 1
            time.sleep(1.0)
            os.kill(proc.pid, signal.SIGSTOP)
            for t in range(1000, 201_000):  # ~20 MB: far beyond what the buffers hold
                t0 = time.perf_counter()
                put(frame_of(t * 1000))
                took = time.perf_counter() - t0
                worst, slow = max(worst, took), slow + (took > 0.01)
                sent += 1
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(2.0)
            for t in range(201_000, 201_100):
                put(frame_of(t * 1000))
                sent += 1
            time.sleep(1.0)
            proc.send_signal(signal.SIGINT)
            status = proc.wait(60)
        finally:
            proc.kill()
    assert status == 3, "a recorder that lost frames says so in its exit status (main: 0)"
    print(f"\nlongest put() while the recorder was stopped: {worst * 1e3:.1f} ms (main: ~5,000 ms, BLOCK)")
    counts = read_log(out).metadata[RECORDER_METADATA]
    frames, lost, steps = int(counts["frames"]), int(counts["lost"]), int(counts["lost_steps"])
    print(f"sent {sent}, recorded {frames}, lost: {lost} by sequence numbers (a lower bound, 8 bits), "
          f"{steps} control steps by their stamps; {slow} puts over 10 ms")  # fmt: skip
    assert worst < 1.0  # the publisher never waited for the stopped reader (main: 5 s, then cut off)
    # sequence numbers are a lower bound: 8 bits, and a jump that lands behind the newest reads as frames
    # arriving late (the log's batches reorder a sender's frames); the stamps give the exact count
    assert frames < sent and 0 <= lost <= sent - frames
    assert 0.99 * (sent - frames) <= steps <= sent - frames  # exact between the first and last recorded
    assert counts.get("lost.1/220", "0") == str(lost)


# -- finding 7: supervision -------------------------------------------------------------------------


# rerun once: its assertion is a wall-clock bound (refused within 5 s, the recorder's exit seen within 30 s)
@pytest.mark.flaky(reruns=1)
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_an_unwritable_log_path_is_reported_within_seconds(tmp_path):
    from helisitl.run import scenario

    t0 = time.monotonic()
    with pytest.raises(launcher.ChildFailed, match="cannot write the log"):
        launcher.run(scenario.load("hover"), "hover", duration=1.0, seed=1, speed=None,
                     log_path="/proc/self/run.mcap", udp=None, quiet=True)  # fmt: skip
    up_front = time.monotonic() - t0
    # a recorder that cannot open its file all the same (the launcher's check passed): seen as it exits
    rid, port = f"unw-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, 255, 190, "launcher", BusConfig.hub(port)) as bus:
        args = ["helisitl.logs.logcli", "record", "--run-id", rid, *BusConfig.member(port).to_args()]
        child = launcher.Child("recorder", [*args, "--out", "/proc/self/run.mcap"])
        t0 = time.monotonic()
        try:
            with pytest.raises(launcher.ChildFailed, match="recorder exited with status 1"):
                launcher._wait_for_recorder(bus, child, 60.0)
        finally:
            child.stop()
        at_exit = time.monotonic() - t0
    print(f"\nunwritable log: refused in {up_front:.2f} s before any child; a recorder's exit seen in {at_exit:.2f} s "
          f"(its start-up included; main: 60 s)")  # fmt: skip
    assert up_front < 5.0 and at_exit < 30.0


def signal_child(proc, pid: int, sig: int) -> None:
    """``sig`` to a child of the launcher ``proc``; a run that already ended fails with what it printed."""
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        proc.wait(30)
        raise AssertionError(f"the run ended before the test's signal (status {proc.returncode}): "
                             f"{proc.stderr.read()[-3000:]}") from None  # fmt: skip


def _fail_time(proc, since: float, timeout: float = 60.0) -> tuple[float, float, str, str]:
    """(wall s from ``since`` to the launcher's first report of the failure, to its exit, stdout, stderr)."""
    import threading

    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), line) for line in proc.stderr))
    reader.start()
    out = proc.stdout.read()
    proc.wait(timeout)
    exited = time.monotonic() - since
    reader.join(10)
    reported = next((t - since for t, line in lines if "heli-sitl:" in line), float("nan"))
    return reported, exited, out, "".join(line for _, line in lines)


def _failure_after(proc, pid: int, sig: int, what: str, timeout: float = 60.0) -> tuple[float, float, str, str]:
    """``sig`` to the launcher's child ``pid``, then :func:`_fail_time` of the run, printed; a stopped child
    is let go on afterwards (SIGCONT: the recorder finishes its file)."""
    signal_child(proc, pid, sig)
    t0 = time.monotonic()
    try:
        took, exited, out, err = _fail_time(proc, t0, timeout)
    finally:
        if sig == signal.SIGSTOP and Path(f"/proc/{pid}").exists():
            os.kill(pid, signal.SIGCONT)
    print(f"\n{what} reported after {took:.2f} s, launcher exited after {exited:.2f} s: "
          f"{err.strip().splitlines()[-1]}")  # fmt: skip
    return took, exited, out, err


# rerun once: its assertion is a wall-clock bound (reported within 5 s, exited within 20 s)
@pytest.mark.flaky(reruns=1)
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_stopped_simulator_fails_the_run_within_seconds_naming_it(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_flight(proc, log)
    sim = next(p for p, c in kids.items() if "simulator.process" in c)
    took, exited, _out, err = _failure_after(proc, sim, signal.SIGSTOP, "stopped simulator")
    assert proc.returncode == 1 and "simulator" in err and "stopped" in err
    assert gone(kids, 20.0)
    assert took < 5.0 and exited < 20.0  # STOPPED_S = 1 s; generous bounds for a loaded 2-core machine


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_recorder_stopped_for_15_s_fails_the_run_naming_it_and_the_log_is_finished(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_flight(proc, log)
    recorder = next(p for p, c in kids.items() if "logcli" in c)
    took, exited, _out, err = _failure_after(proc, recorder, signal.SIGSTOP, "stopped recorder", timeout=15.0)
    assert proc.returncode == 1 and "recorder" in err.splitlines()[-1] and "stopped" in err
    assert took < 5.0
    assert gone(kids, 20.0)
    reader = read_log(log)  # the launcher let it go on (SIGCONT) to finish its file
    assert not reader.truncated and sum(1 for _ in read_log(log, order="file")) > 1000


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_killed_recorder_fails_the_run_and_its_log_reads_to_the_last_flush(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_flight(proc, log)
    recorder = next(p for p, c in kids.items() if "logcli" in c)
    took, exited, out, err = _failure_after(proc, recorder, signal.SIGKILL, "killed recorder")
    assert proc.returncode == 1 and "recorder exited with status -9" in err and took < 5.0
    assert "log:" not in out and "max" not in out  # no metrics printed
    assert gone(kids, 20.0)
    reader = read_log(log)
    assert reader.truncated and sum(1 for _ in read_log(log, order="file")) > 1000  # flushed at least once a second


# rerun once: its assertion is a wall-clock bound (no child left 5 s after SIGTERM)
@pytest.mark.flaky(reruns=1)
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_sigterm_to_the_launcher_leaves_no_child_after_5_s_and_a_finished_log(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_flight(proc, log)
    os.kill(proc.pid, signal.SIGTERM)  # the launcher alone, as a service manager or `kill` does
    t0 = time.monotonic()
    assert gone(kids, 5.0), f"children left 5 s after SIGTERM: {children_of(proc.pid) or kids}"
    took = time.monotonic() - t0
    proc.communicate(timeout=30)
    print(f"\nSIGTERM: every child gone after {took:.2f} s")
    assert proc.returncode != 0
    assert not read_log(log).truncated  # the recorder finished its file (main: SIGKILLed by the death signal)


# -- verified (earlier work): a child of the guard dies with its parent --------------------------


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_child_started_through_the_guard_dies_when_its_parent_is_killed(tmp_path):
    (tmp_path / "sleeper.py").write_text("import time\ntime.sleep(60)\n")
    parent_code = (
        "import os, subprocess, sys\n"
        "from helisitl.run import guard\n"
        "env = {**os.environ, guard.PARENT_ENV: str(os.getpid())}\n"
        "p = subprocess.Popen([sys.executable, '-m', 'helisitl.run.guard', 'sleeper'], env=env)\n"
        "print(p.pid, flush=True)\n"
        "p.wait()\n"
    )
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{REPO}"}
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True, env=env)
    child = int(parent.stdout.readline())
    time.sleep(0.5)
    parent.kill()
    parent.wait()
    assert gone([child], 5.0)


# -- simulated time standing still: a hang fails within seconds, an overloaded machine does not --


def _child(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _watched(code: str, seconds: float) -> tuple[bool, str]:
    proc = _child(code)
    try:
        time.sleep(0.5)  # past its start-up (imports: CPU that a hung pair would not show either)
        watch = launcher.StallWatch([proc.pid])
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            watch.look()
            time.sleep(launcher.PROGRESS_POLL_S)
        return watch.busy(seconds)
    finally:
        proc.kill()
        proc.wait()


def test_a_sleeping_pair_is_a_hang_and_a_spinning_one_is_an_overloaded_machine():
    """CI (session 5): a run on a 2-core machine loaded by two parallel SITL runs and two CPU burners
    failed as 'no simulated-time progress for 2.0 s' with the autopilot runnable. Only an idle pair
    fails after NO_PROGRESS_S now; a busy one gets BUSY_STALL_S."""
    idle, seen_idle = _watched("import time; time.sleep(60)", 1.0)
    busy, seen_busy = _watched("while True: pass", 1.0)
    print(f"\nasleep: {seen_idle}\nspinning: {seen_busy}")
    assert not idle and busy


def test_sigusr1_makes_a_guarded_child_print_the_stack_of_each_thread(tmp_path):
    (tmp_path / "hangs_here.py").write_text("import threading, time\n"
                                            "threading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n"
                                            "print('up', flush=True)\n"
                                            "time.sleep(60)\n")  # fmt: skip
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen([sys.executable, "-m", "helisitl.run.guard", "hangs_here"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "up"
        proc.send_signal(signal.SIGUSR1)
        time.sleep(0.5)
        assert proc.poll() is None  # printing its stacks does not stop it
    finally:
        proc.kill()
        _out, err = proc.communicate(timeout=10)
    assert "Thread 0x" in err and "Current thread 0x" in err and "hangs_here.py" in err, err  # both threads


# rerun once: its assertion is a wall-clock bound (reported within 5 s, as by the launcher)
@pytest.mark.flaky(reruns=1)
@pytest.mark.timeout(240)
@pytest.mark.heli(scenario="hover", duration=60.0)
def test_a_stopped_autopilot_fails_a_plugin_run_within_the_launchers_bound_naming_it(heli):
    """The plugin's runs are supervised as ``heli-sitl run`` is: one supervisor (helisitl.run.supervisor)."""
    from helisitl.run.supervisor import STOPPED_S
    from helisitl.testing.harness import RunFailed

    heli.fly_until(1.0)
    autopilot = heli.children["autopilot"]
    os.kill(autopilot.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        with pytest.raises(RunFailed, match=r"autopilot \(pid \d+\) is stopped \(SIGSTOP\)"):
            heli.fly_until(50.0)  # main: simulated time stood still until the wall-clock fallback (30 s and more)
        took = time.monotonic() - t0
        report = heli.report()
    finally:
        os.kill(autopilot.pid, signal.SIGCONT)
    print(f"\nstopped autopilot reported by the plugin's run after {took:.2f} s")
    assert "autopilot stopped" in report
    assert STOPPED_S <= took < 5.0  # the launcher's bound (test_a_stopped_simulator_fails_the_run_within_seconds)
