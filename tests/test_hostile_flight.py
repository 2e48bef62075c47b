"""Issue 12, acceptance: hostile input and faults during a flight on real processes.

(a) 100,000 hostile frames (helisitl/run/hostile.py) published on the run's bus keys during a hover,
(b) the same at the UDP bridge, (c) 5 % loss and up to 5 ms delay on the lockstep exchange
(helisitl/testing/faults.py): no process dies, every broken frame is counted by the processes
that see it (the recorder's ``rx.*`` counts, the autopilot's HELI_LINK_STATS, the bridge's
counters), the bounds hold, the vehicle is still armed and flying its trajectory, the log is complete
(every lockstep frame in it, finished by the recorder), and in lockstep no step is lost or repeated.
"""

from __future__ import annotations

import os
import re
import socket
import time
from collections import Counter

import pytest

from helisitl.logs.recorder import RECORDER_METADATA, read_log
from helisitl.protocol.constants import AUTOPILOT_COMPID, MAV_MODE_FLAG_SAFETY_ARMED, SIM_COMPID
from helisitl.protocol.frames import FastReader, FrameDecoder, LinkCounters
from helisitl.run import hostile
from helisitl.testing import faults
from helisitl.transport import bus as busmod
from helisitl.transport.bridge import start_bridge

N_FRAMES = 100_000
LINE_FRAMES = 5_000  # broken ODOMETRY on the autopilot's private state line, one per 20 of the bus burst
# frames per wall second at most (see _pace): the recorder's share of 2 loaded cores keeps up with the bus
# burst and the autopilot's replies to it at 4000/s (at 8000/s it missed 0.02-1 % of them under a benchmark)
BUS_RATE, UDP_RATE = 4000.0, 8000.0
BURST, PAUSE_S = 10_000, 0.5  # ... in bursts of BURST frames with PAUSE_S wall seconds between them
SPEED = 2.0  # the flight paced at 2x real time, as the module fixtures' (a burst of wall seconds meets a hover)
# simulated seconds the floods' simulator may run: the test ends it. 300 s ran out under load (the paced UDP
# burst took over 150 s of wall time beside two CPU burners and -n 2), the simulator finished mid-burst
FLOOD_DURATION = 3600
SEED = 12
PERIOD_US = 4000  # the hover scenario's control frame (250 Hz)
HOVER = {"Z": (-10.5, -9.5), "X": (-0.5, 0.5), "Y": (-0.5, 0.5), "phi": (-5, 5), "theta": (-5, 5)}
# what the vehicle itself never sends: such a frame under its ids in the log came from someone else
NEVER_FROM_VEHICLE = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
                      "HELI_TRAJECTORY", "HELI_BOUNDARY_REQUEST", "SET_POSITION_TARGET_LOCAL_NED",
                      "SET_POSITION_TARGET_GLOBAL_INT")  # fmt: skip


# HELI_HOSTILE_MIX=broken fires broken frames only: the counting without the handlers' refusals (a branch
# without the issue-12 fixes of the handlers passes that way)
MIX = {k: v for k, v in hostile.DEFAULT_MIX.items() if k != "bad_content"} if os.environ.get(
    "HELI_HOSTILE_MIX") == "broken" else None  # fmt: skip


@pytest.fixture(scope="module")
def frames():
    return hostile.generate(N_FRAMES, SEED, MIX)


# -- the generator ---------------------------------------------------------------------------------
def test_the_generator_is_seeded_and_labels_every_frame_exactly(frames):
    assert len(frames) == N_FRAMES
    assert hostile.generate(3000, SEED) == hostile.generate(3000, SEED)  # seeded: the same frames again
    assert hostile.generate(3000, SEED + 1) != hostile.generate(3000, SEED)
    check = FrameDecoder()
    for f in frames:
        decoded = check.decode(f.frame)
        assert (decoded is None) == f.broken, f  # broken: dropped by the receive path; bad content: decodes
        if not f.broken:
            assert decoded.get_type() == f.name and (decoded.get_srcSystem(), decoded.get_srcComponent()) == f.src
            assert f.key not in hostile.VEHICLE_IDS  # well formed: never under the vehicle's own key
    tally = hostile.tally(frames)
    assert all(t["frames"] > 3000 and 0 < t["spoofed"] < t["frames"] for t in tally.values()), tally


def test_every_message_the_stack_handles_gets_bad_contents(frames):
    from autopilot import process as autopilot_process

    handled = {*autopilot_process.SERVICE_NAMES, "SYSTEM_TIME", "ODOMETRY",
               "HIL_ACTUATOR_CONTROLS", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED",
               "SET_POSITION_TARGET_GLOBAL_INT"}  # fmt: skip
    assert handled <= set(hostile.CONTENT_MESSAGES)
    named = {f.name for f in frames if f.kind == "bad_content"}
    assert named == set(hostile.CONTENT_MESSAGES)
    spoofed = {f.name for f in frames if f.kind == "bad_content" and f.spoofed}
    assert spoofed == named


# -- helpers ---------------------------------------------------------------------------------------
def _stamps(path, topic: str, name: str) -> list[int]:
    return _stamps_of(_frames(path, {topic})[topic], name)


def _frames(path, topics) -> dict[str, list[bytes]]:
    """The frames of each of ``topics`` (exact names), in file order, from one pass over the log (a pass
    over a burst's ~30 MB log takes seconds on this machine)."""
    out = {topic: [] for topic in topics}
    for topic, _, data in read_log(path, topics=out.__contains__, order="file"):
        out[topic].append(data)
    return out


def _stamps_of(frames, name: str) -> list[int]:
    reader = FastReader(name, LinkCounters())
    return [reader.read(data)[0] for data in frames]


def _recorder_counts(path) -> dict[str, str]:
    meta = read_log(path).metadata
    assert RECORDER_METADATA in meta, "the recorder did not finish the log"
    return meta[RECORDER_METADATA]


LOCKSTEP_TOPICS = {name: f"/raw/1/{comp}/{name}" for comp, name in ((SIM_COMPID, "ODOMETRY"),
                   (AUTOPILOT_COMPID, "HIL_ACTUATOR_CONTROLS"), (SIM_COMPID, "HELI_SIM_TRUTH"))}  # fmt: skip
LINK_STATS_TOPIC = f"/raw/1/{AUTOPILOT_COMPID}/HELI_LINK_STATS"


def _assert_lockstep_complete(path, *, first_us: int = 0, frames=None) -> list[int]:
    """Every control frame of the run is in the log: the states (re-sent ones once more), the truth the
    simulator publishes once per stepped frame, the controller's internals once per controller step.
    ``frames``: :func:`_frames` of at least :data:`LOCKSTEP_TOPICS`, if read already. A frame missing fails,
    counted as lost by the recorder or not: the log of a flood is complete."""
    frames = _frames(path, set(LOCKSTEP_TOPICS.values())) if frames is None else frames
    stamps = {name: _stamps_of(frames[topic], name) for name, topic in LOCKSTEP_TOPICS.items()}
    states = sorted(set(stamps["ODOMETRY"]))
    assert states and states[0] == first_us
    every = set(range(first_us, states[-1] + 1, PERIOD_US))
    truth = stamps["HELI_SIM_TRUTH"]
    assert truth[0] == first_us and truth == sorted(set(truth)), "simulated time not one step per frame"
    missing = {
        "states": sorted(every - set(states)),
        "commands": sorted(every - set(stamps["HIL_ACTUATOR_CONTROLS"]) - {states[-1]}),  # the last: the end
        "truth": sorted(every - set(truth) - {states[-1]}),
    }
    n = sum(len(v) for v in missing.values())
    assert n == 0, f"{n} lockstep frames missing from the log of {len(every)} frames: " + str(
        {k: v[:5] for k, v in missing.items() if v}
    )
    return truth


def _assert_clock_was_the_simulators(run, fired_until: float, forged: int) -> None:
    """Only the simulator moved the clock of the test's waits: the ``forged`` SYSTEM_TIMEs of the burst that
    reached the vehicle on other keys (stamps up to 2^64 us, broken ones too) were each ignored and counted,
    and simulated time stayed the flight's."""
    assert fired_until < run.options.duration, f"a forged SYSTEM_TIME moved the clock to {fired_until} s"
    assert run.vehicle.ignored_clock == forged, (run.vehicle.ignored_clock, forged)
    print(f"\n  clock: {forged} forged SYSTEM_TIME ignored and counted, t = {run.time():.2f} s at the end")


def _assert_flight_held(run) -> None:
    run.hold_within(2.0, **HOVER)
    beat = run.vehicle.last["HEARTBEAT"]
    assert run.vehicle.telemetry.mode() == "trajectory", "a hostile frame changed the mode"
    assert beat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED, "a hostile frame disarmed the vehicle"
    m = run.metrics()
    assert not m["lost"]
    for axis in ("X", "Y", "Z", "phi", "theta", "psi"):
        assert m[axis]["violation_time_s"] == 0.0, (axis, m[axis])


def _link_stats(frames) -> dict:
    """The autopilot's last HELI_LINK_STATS in the log (its ODOMETRY receive counters), of :func:`_frames`."""
    msg = None
    check = FrameDecoder()
    for data in frames[LINK_STATS_TOPIC]:
        msg = check.decode(data)
    assert msg is not None, "no HELI_LINK_STATS from the autopilot in the log"
    return {k: getattr(msg, k) for k in ("frames_ok", "bad_crc", "bad_length", "unknown_id")}


def _expected_odometry_drops(frames, keys=None) -> dict:
    """What the autopilot's ODOMETRY reader counts of the ``frames`` named ODOMETRY (under ``keys``)."""
    reader = FastReader("ODOMETRY", LinkCounters())
    for f in frames:
        if f.name == "ODOMETRY" and f.broken and (keys is None or f.key in keys):
            reader.read(f.frame)
    c = reader.counters
    return {"bad_crc": c.bad_crc, "bad_length": c.bad_length, "unknown_id": c.unknown_id}


# exact topics (read_log takes a list as prefixes: HELI_TRAJECTORY would take the vehicle's own HELI_TRAJECTORY_ACK)
SPOOF_TOPICS = {f"/raw/1/{comp}/{name}" for comp in (AUTOPILOT_COMPID, SIM_COMPID) for name in NEVER_FROM_VEHICLE}


def _pace(i: int, start: float, rate: float) -> None:
    """At most ``rate`` frames per wall second, with a pause after every BURST frames. The recorder (the
    slowest reader: every key, every frame written) keeps up with that on this loaded 2-core machine
    while it records the flight; without it the recorder falls behind, zenoh's BLOCK back-pressure
    stalls the sender, and the log silently misses the rest of the burst, and with an unpaced burst
    40 % of the autopilot's frames too ("dropped 0": issue 12's silent loss, its transport part)."""
    if i % 100 == 0:
        ahead = start + i / rate + (i // BURST) * PAUSE_S - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)


def _lost_positions(path, frames) -> str:
    """Where in the burst the frames the recorder did not count were (a diagnosis for a failure)."""
    recorded = Counter(data for _, _, data in read_log(path, order="file", topics=lambda t: t.startswith("/bad/")))
    lost = []
    for i, f in enumerate(frames):
        if f.broken:
            if recorded[f.frame] > 0:
                recorded[f.frame] -= 1
            else:
                lost.append(i)
    if not lost:
        return "none"
    return f"{len(lost)} lost, first at frame {lost[0]}, last at {lost[-1]}, deciles " + str(
        [sum(1 for i in lost if k * len(frames) // 10 <= i < (k + 1) * len(frames) // 10) for k in range(10)]
    )


def _phases(wall0, start, fire_s, held_at, closed_at, checks_at) -> str:
    """Where a burst test's wall time went (its budget: the suite under 10 minutes on this machine)."""
    return (
        f" (to the burst {start - wall0:.1f}, after it {held_at - start - fire_s:.1f}, flight held "
        f"{closed_at - held_at:.1f}, close {checks_at - closed_at:.1f}, checks {time.monotonic() - checks_at:.1f})"
    )


def _fired_per_kind(frames) -> str:
    """Fired per kind (spoofed: claiming the vehicle's ids), and the bad contents per message refused."""
    tally = hostile.tally(frames)
    lines = ["  fired per kind: " + ", ".join(f"{k} {t['frames']} ({t['spoofed']} spoofed)" for k, t in tally.items())]
    return "\n".join(lines)


class _GroundStation:
    """The test's vehicle (255/190) beats as a ground station at 1 Hz of wall time while the burst flies, from
    a thread of its own (the sending loop may wait seconds on a loaded machine). The burst's HEARTBEATs of
    type GCS from system 255 are the watched ground station's to the autopilot (SYSID_MYGCS: a system id);
    with no ground station beating after them, its GCS-lost failsafe switched trajectory to hold whenever a
    gap in the burst lasted 5 s of both clocks (a loaded run: "FAILSAFE ground station lost: hold" at 16 s)."""

    def __init__(self, run):
        import threading

        self.bus, self.stop = run._bus, threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True)

    def _beat(self) -> None:
        from helisitl.protocol.constants import MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE, MAV_TYPE_GCS

        while True:
            try:
                self.bus.publish(self.bus.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                                               MAV_STATE_ACTIVE))  # fmt: skip
            except Exception:  # noqa: BLE001 - the test closed the run (and its bus) first: nothing to beat for
                return
            if self.stop.wait(1.0):
                return

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5.0)


@pytest.fixture
def ground_station(heli):
    with _GroundStation(heli) as station:
        yield station


def _live(run, every: int, i: int) -> None:
    if i % every == 0:  # (every 1000th wait of the UDP window too)
        run.vehicle.pump()  # its subscriptions must be read: unread, they would hold the bus up
        run.check()  # every process still running


# -- (a) on the bus --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def line_frames():
    return hostile.lockstep_frames(LINE_FRAMES, SEED + 1)


# one flood at a time (pytest -n 2 gave each its own core, and two floods beside two stacks on 2 cores left the
# recorder behind for seconds: 300-1,700 of the autopilot's commands dropped from the log, 1 run in 3)
@pytest.mark.xdist_group("flood")
@pytest.mark.heli(scenario="hover", duration=FLOOD_DURATION, speed=SPEED)
def test_100k_hostile_frames_on_the_bus_keys_change_nothing_and_are_all_counted(heli, frames, line_frames,
                                                                               ground_station):  # fmt: skip
    wall0 = time.monotonic()
    heli.fly_until(1.0)
    # sent from the test's own session, the hub of the run: linked to every process since they started.
    # A session opened for the burst loses frames silently: those sent before zenoh's gossip links it to
    # a process, and (seen three times here, 40-90 % of a burst) everything after its link to the busy
    # recorder was cut by back-pressure; the transport part is about that loss.
    bus = heli._bus
    # The hostile sender waits for the slowest reader (zenoh BLOCK) rather than drops for it (the bus's DROP
    # default): a loaded machine's recorder falling behind otherwise misses ~1 % of a burst (seen: 990 frames
    # of 80-90k), which it counts as loss by the foreign senders' sequence numbers, but the exact count of
    # each broken frame is what this test checks. The pacing below keeps the waits short.
    bus.blocking.update(hostile.CONTENT_MESSAGES)
    # and broken states on the simulator's private line to the autopilot, which the run's keys no longer feed
    state_line = bus.session.declare_publisher(busmod.lockstep_key(heli.run_id, 1, SIM_COMPID, "ODOMETRY"))
    every = N_FRAMES // LINE_FRAMES
    t0, start = heli.time(), time.monotonic()
    try:
        for i, f in enumerate(frames):
            _pace(i, start, BUS_RATE)
            bus.publish_frame(f.name, f.frame, sysid=f.key[0], compid=f.key[1])
            if i % every == 0:
                state_line.put(line_frames[i // every].frame)
            _live(heli, 2000, i)
    finally:
        state_line.undeclare()
    fire_s = time.monotonic() - start
    heli.check()
    fired_until = heli.time()
    # the autopilot reports its receive counters at 1 Hz of simulated time: fly on for the burst to show
    heli.fly_until(fired_until + 2.0)
    held_at = time.monotonic()
    _assert_flight_held(heli)
    # every sample under a SYSTEM_TIME key but the simulator's (those there are all broken: the decoder drops them)
    _assert_clock_was_the_simulators(heli, fired_until, sum(1 for f in frames if f.name == "SYSTEM_TIME"
                                                            and f.key != (1, SIM_COMPID)))  # fmt: skip
    closed_at = time.monotonic()
    heli.close()  # the recorder finishes the log
    checks_at = time.monotonic()
    path = heli.log_path
    counts = _recorder_counts(path)
    want = hostile.expected_drops(frames)
    got = {k: int(counts[f"rx.{k}"]) for k in ("bad_crc", "bad_length", "unknown_id", "bad_signature")}
    if sum(got.values()) != want.dropped:
        print("\nlost broken frames:", _lost_positions(path, frames))
    assert got == {"bad_crc": want.bad_crc, "bad_length": want.bad_length, "unknown_id": want.unknown_id,
                   "bad_signature": 0}, "the recorder did not count every broken frame"  # fmt: skip
    assert int(counts["write_errors"]) == 0
    # the log is complete, and says so: no broken or foreign frame faked a loss of steps (it did: "lost
    # 4584333199295877 control steps", the recorder exiting 3). Its count by the 8-bit sequence numbers
    # (a bound, not exact: a sender's frames published between two of its log batches may pass for a gap)
    # went from 241056 to some hundreds with the batches' span bounded (BATCH_MAX_SEQ); printed, not held
    assert counts["lost_steps"] == "0", {k: v for k, v in counts.items() if "lost" in k}
    # the autopilot reads the state on the simulator's private line only (issue 10): it counted every broken
    # frame fired there, and none of the ODOMETRY fired at the run's keys reached it
    logged = _frames(path, {*LOCKSTEP_TOPICS.values(), LINK_STATS_TOPIC})
    link = _link_stats(logged)
    bad = {k: link[k] for k in ("bad_crc", "bad_length", "unknown_id")}
    on_line, on_keys = _expected_odometry_drops(line_frames), _expected_odometry_drops(frames)
    assert bad == on_line, (
        f"the autopilot's state reader counted {bad}: fired on its line {on_line}, on the keys {on_keys}"
    )
    assert sum(bad.values()) == len(line_frames) and sum(on_keys.values()) > 1000
    _assert_lockstep_complete(path, frames=logged)
    wall = time.monotonic() - wall0
    print(f"\nbus: {N_FRAMES} frames in {fire_s:.1f} s wall, t={t0:.2f}..{fired_until:.2f} s, test {wall:.1f} s wall"
          + _phases(wall0, start, fire_s, held_at, closed_at, checks_at))  # fmt: skip
    print(_fired_per_kind(frames) + f"\n  recorder counted {got} (write errors {counts['write_errors']}, "
          f"lost {counts.get('lost')}, lost steps {counts.get('lost_steps')})")  # fmt: skip
    print(f"  + {len(line_frames)} broken ODOMETRY on the lockstep line: the autopilot's state reader counted {bad}")


# -- (b) at the UDP bridge -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def datagrams(frames):
    """What the bridge's receive path must count of the burst, from one pass: the cumulative count events
    (good + dropped frames) after each datagram, the final counters, and the good frames of foreign ids."""
    check = FrameDecoder()
    events, total, foreign_ok = [], 0, 0
    for f in frames:
        before = check.counters.frames_ok + check.counters.dropped
        foreign_ok += sum(1 for m in check.decode_datagram(f.frame) if m.get_srcSystem() != 1)
        total += check.counters.frames_ok + check.counters.dropped - before
        events.append(total)
    return events, check.counters, foreign_ok


@pytest.mark.xdist_group("flood")
@pytest.mark.heli(scenario="hover", duration=FLOOD_DURATION, speed=SPEED)
def test_100k_hostile_datagrams_at_the_udp_bridge_change_nothing_and_are_all_counted(
    heli, frames, datagrams, udp_port, ground_station
):
    wall0 = time.monotonic()
    heli.fly_until(1.0)
    events, want, foreign_ok = datagrams
    # the bridge on the run's hub session, as `heli-sitl run --udp` has it on the launcher's
    bridge = start_bridge(heli._bus, f"udpin:127.0.0.1:{udp_port}")
    sock = faults._udp_socket()
    try:
        sock.setblocking(False)
        bridge.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        c = bridge.udp_counters
        t0, start = heli.time(), time.monotonic()
        for i, f in enumerate(frames):
            _pace(i, start, UDP_RATE)
            # a few datagrams in flight at most (none behind a big one): what the kernel drops when the
            # bridge's socket is full is not the bridge's loss, and would make the count inexact
            window = 0 if len(f.frame) > 2000 else 100
            deadline = time.monotonic() + 30.0
            while i and events[i - 1] - (c.frames_ok + c.dropped) > window and time.monotonic() < deadline:
                time.sleep(0.0002)
            sock.sendto(f.frame, ("127.0.0.1", udp_port))
            _live(heli, 2000, i)
        fire_s = time.monotonic() - start
        deadline = time.monotonic() + 30.0
        while c.frames_ok + c.dropped < events[-1] and time.monotonic() < deadline:
            time.sleep(0.01)
        fired_until = heli.time()
        counted = c.as_dict()
        time.sleep(0.2)  # the receive thread counts a frame before it publishes it
        relayed = bridge.sent_to_bus
        heli.fly_until(fired_until + 2.0)
    finally:
        bridge.close()
        sock.close()
    held_at = time.monotonic()
    _assert_flight_held(heli)
    # the bridge relays the good frames of foreign ids only, under their own ids: never the simulator's key
    check = FrameDecoder()
    _assert_clock_was_the_simulators(heli, fired_until, sum(
        1 for f in frames for m in check.decode_datagram(f.frame)
        if m.get_type() == "SYSTEM_TIME" and m.get_srcSystem() != 1))  # fmt: skip
    closed_at = time.monotonic()
    heli.close()
    checks_at = time.monotonic()
    assert {k: counted[k] for k in ("frames_ok", "bad_crc", "bad_length", "unknown_id")} == {
        "frames_ok": want.frames_ok, "bad_crc": want.bad_crc, "bad_length": want.bad_length,
        "unknown_id": want.unknown_id}, "the bridge did not count every datagram"  # fmt: skip
    assert relayed == foreign_ok, f"the bridge relayed {relayed - foreign_ok} frames claiming the vehicle's ids"
    logged = _frames(heli.log_path, {*LOCKSTEP_TOPICS.values(), *SPOOF_TOPICS})
    spoofs = sum(len(logged[topic]) for topic in SPOOF_TOPICS)
    assert spoofs == 0, f"{spoofs} frames claiming the vehicle's ids reached the bus"
    counts = _recorder_counts(heli.log_path)
    assert int(counts["write_errors"]) == 0
    assert counts["lost_steps"] == "0", {k: v for k, v in counts.items() if "lost" in k}
    _assert_lockstep_complete(heli.log_path, frames=logged)
    wall = time.monotonic() - wall0
    print(
        f"\nudp: {N_FRAMES} datagrams in {fire_s:.1f} s wall, t={t0:.2f}..{fired_until:.2f} s, test {wall:.1f} s wall"
        + _phases(wall0, start, fire_s, held_at, closed_at, checks_at)
    )
    print(_fired_per_kind(frames) + f"\n  bridge counted {counted}, relayed {relayed} (foreign, well formed); "
          f"recorder: lost {counts.get('lost')}, lost steps {counts.get('lost_steps')}")  # fmt: skip


# -- (c) loss and delay on the lockstep exchange ---------------------------------------------------
LOSSY = "drop=0.05,delay_ms=5,seed=3,names=ODOMETRY+HIL_ACTUATOR_CONTROLS,procs=sim+autopilot,lines=lockstep"
LOSSY_DURATION = 6.0


@pytest.fixture
def lossy_lockstep(monkeypatch):
    """The run's simulator and autopilot lose 5 % of the lockstep samples and delay the rest 0-5 ms."""
    monkeypatch.setenv(faults.ENV, LOSSY)


@pytest.mark.heli(scenario="hover", duration=LOSSY_DURATION, sim_args=("--resend", "0.02", "--max-silent", "500"))
def test_loss_and_delay_on_the_lockstep_bus_lose_and_repeat_no_step(lossy_lockstep, heli):
    t_wall = time.monotonic()
    heli.fly_until(2.0)
    print(f"\nflying t=2 s after {time.monotonic() - t_wall:.1f} s of wall time")
    _assert_flight_held(heli)
    sim = heli.children["simulator"]
    deadline = time.monotonic() + 120.0
    while sim.poll() is None and time.monotonic() < deadline:
        heli.vehicle.pump()
        time.sleep(0.02)
    assert sim.poll() == 0, "the simulator did not finish its run"
    print(f"simulator done after {time.monotonic() - t_wall:.1f} s of wall time")
    heli.close()
    path = heli.log_path
    truth = _assert_lockstep_complete(path)
    frames = round(LOSSY_DURATION * 1e6 / PERIOD_US)
    assert len(truth) == frames  # every frame stepped exactly once
    ctrl = _stamps(path, f"/raw/1/{AUTOPILOT_COMPID}/HELI_CTRL_POS", "HELI_CTRL_POS")
    assert ctrl == list(range(0, frames * PERIOD_US, PERIOD_US)), "the controller stepped twice or skipped a frame"
    summary = [e for _, _, e in read_log(path, topics=["/log/sim"]) if "finished" in e.get("message", "")]
    assert summary, "no summary from the simulator"
    resends = int(re.search(r"(\d+) resends", summary[-1]["message"]).group(1))
    assert resends > 0.02 * frames, summary[-1]["message"]  # the faults did happen, and were survived
    out = (heli.directory / "simulator.out").read_text()
    assert "heli faults [sim]" in out and " dropped" in out
    print(f"\nlossy lockstep: {frames} frames, {summary[-1]['message']}")
