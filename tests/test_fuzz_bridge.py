"""A fuzzer at the UDP bridge of ``heli-sitl run --scenario hover --speed 2 --udp udpin:127.0.0.1:PORT``:
100,000 datagrams during the hover, half of them broken or with bad contents (:func:`hostile.generate`),
half well-formed ground-station traffic from random system ids and from 255 (:func:`hostile.requests`:
disarm without the force code, arm, every mode, mission start, mission and parameter transfers, message
requests, forged SYSTEM_TIME). The flight must not notice: the vehicle stays armed and inside its bounds,
the run ends with status 0 and its metrics, and the launcher's clock moves only with the simulator's (one
forged SYSTEM_TIME made it see t = 4e12 s and stop a run).

Loopback only, bounded: 100,000 datagrams paced at 4,000 per wall second in bursts of 5,000 with a second
between them (about 45 wall seconds), during a flight of 120 simulated seconds paced at twice real time.
"""

from __future__ import annotations

import json
import random
import re
import socket
import subprocess
import sys
import time
from collections import Counter

import pytest
from fakes import decoded_frames

from helisitl.logs.recorder import read_log
from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MODE_NAMES,
    SIM_COMPID,
    STANDBY,
)
from helisitl.protocol.frames import FrameDecoder
from helisitl.testing import hostile
from helisitl.testing.clients import free_udp_port

# one flood at a time (test_hostile_flight: two side by side on 2 cores left the recorder seconds behind)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(400), pytest.mark.xdist_group("flood")]

N_DATAGRAMS = 100_000
SEED = 20
RATE, BURST, PAUSE_S = 4000.0, 5000, 1.0  # datagrams per wall second, in bursts with pauses between them
SPEED, DURATION = 2.0, 120.0  # the flight: paced at 2x real time, long enough to outlast the fuzz at that pace
FIRE_FROM_S = 3.0  # simulated time at which the fuzzer starts: the climb from 9 m is over
AXES = ("X", "Y", "Z", "phi", "theta", "psi")
ONBOARD = dialect.load().MAV_TYPE_ONBOARD_CONTROLLER  # the watcher's HEARTBEAT: not a ground station's


@pytest.fixture(scope="module")
def datagrams():
    """The fuzz, shuffled (seeded): broken frames and bad contents, and a ground station's valid traffic."""
    frames = hostile.generate(N_DATAGRAMS // 2, SEED) + hostile.requests(N_DATAGRAMS - N_DATAGRAMS // 2, SEED)
    random.Random(SEED).shuffle(frames)
    return frames


def _watcher(port: int):
    """A listening client of the bridge (pymavlink), to see the vehicle's simulated time."""
    conn = dialect.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190)
    conn.mav.heartbeat_send(ONBOARD, MAV_AUTOPILOT_INVALID, 0, 0, 0)  # our address, without being a GCS
    return conn


def _sim_time(conn) -> float | None:
    """Simulated seconds of the vehicle's latest ATTITUDE, reading what has arrived (never blocking)."""
    t, msg = None, None
    while (msg := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
        if msg.get_srcSystem() == 1 and msg.get_srcComponent() == AUTOPILOT_COMPID:
            t = msg.time_boot_ms / 1000
    return t


def _wait_flying(run, conn, stderr_path, at: float, timeout: float = 180.0) -> float:
    deadline, last = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        if run.poll() is not None:
            raise AssertionError(f"the run exited with {run.returncode} before the fuzz:\n{stderr_path.read_text()}")
        conn.mav.heartbeat_send(ONBOARD, MAV_AUTOPILOT_INVALID, 0, 0, 0)
        t = _sim_time(conn)
        last = t if t is not None else last
        if last is not None and last >= at:
            return last
        time.sleep(0.1)
    raise AssertionError(f"the vehicle's clock did not reach t = {at} s within {timeout} s (last seen {last})")


def _fire(run, frames, port: int) -> tuple[int, float]:
    """Every datagram, paced; returns (how many the kernel refused to send, wall seconds)."""
    refused, start = 0, time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setblocking(False)
        for i, f in enumerate(frames):
            if i % 100 == 0:
                ahead = start + i / RATE + (i // BURST) * PAUSE_S - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
                assert run.poll() is None, f"the run exited with {run.returncode} during the fuzz, at datagram {i}"
            try:
                sock.sendto(f.frame, ("127.0.0.1", port))
            except (BlockingIOError, OSError):
                refused += 1
    return refused, time.monotonic() - start


def test_100k_fuzzed_datagrams_at_the_bridge_of_a_hover_end_no_flight(tmp_path, datagrams):
    port = free_udp_port()
    log, metrics_path = tmp_path / "fuzz.mcap", tmp_path / "metrics.json"
    stdout_path, stderr_path = tmp_path / "run.out", tmp_path / "run.err"
    with open(stdout_path, "w") as out, open(stderr_path, "w") as err:
        run = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--speed",
                                repr(SPEED), "--duration", repr(DURATION), "--udp", f"udpin:127.0.0.1:{port}",
                                "--log", str(log), "--metrics-json", str(metrics_path)],
                               stdout=out, stderr=err, stdin=subprocess.DEVNULL)  # fmt: skip
    conn = _watcher(port)
    try:
        t0 = _wait_flying(run, conn, stderr_path, FIRE_FROM_S)
        refused, fire_s = _fire(run, datagrams, port)
        t1 = _sim_time(conn)
        assert run.poll() is None, "the flight ended before the fuzz did"
        run.wait(timeout=DURATION / SPEED * 3 + 120)
    finally:
        conn.close()
        if run.poll() is None:
            run.kill()
            run.wait()
    stderr = stderr_path.read_text()
    vehicle = f"/raw/1/{AUTOPILOT_COMPID}/"
    beats, texts, clock = [], [], []
    for topic, t, msg in decoded_frames(
        log, [vehicle + "HEARTBEAT", vehicle + "STATUSTEXT", f"/raw/1/{SIM_COMPID}/SYSTEM_TIME"]
    ):
        if topic.endswith("HEARTBEAT"):
            beats.append((t * 1e-9, bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), msg.custom_mode))
        elif topic.endswith("STATUSTEXT"):
            texts.append((t * 1e-9, msg.text))
        else:
            clock.append(msg.time_unix_usec)
    flying = [i for i, (_, armed, mode) in enumerate(beats) if armed and mode != STANDBY]
    assert flying, "the vehicle never flew"
    grounded = [
        (t, MODE_NAMES.get(mode, mode), armed) for t, armed, mode in beats[flying[0] :] if not armed or mode == STANDBY
    ]
    said = [f"t={t:.2f} {text}" for t, text in texts if re.search(r"disarm|standby", text)]
    assert not grounded, f"the fuzz grounded the vehicle in flight: first {grounded[0]}; it said {said[:8]}"
    assert run.returncode == 0, f"heli-sitl run exited with {run.returncode}:\n{stderr}"
    assert "no simulated-time progress" not in stderr, stderr  # the launcher's clock never stood still
    assert clock == sorted(clock) and clock[-1] >= (DURATION - 0.1) * 1e6, "the simulator's clock did not run through"

    metrics = json.loads(metrics_path.read_text())
    assert metrics["duration_s"] == pytest.approx(DURATION, abs=0.1), "the run did not fly its whole duration"
    assert not metrics["lost"]
    outside = {axis: metrics[axis]["violation_time_s"] for axis in AXES if metrics[axis]["violation_time_s"] > 0}
    assert not outside, f"outside its bounds (s): {outside}"

    foreign = Counter()
    for topic, _, _ in read_log(log, topics=lambda t: t.startswith("/raw/") and not t.startswith("/raw/1/")):
        foreign[topic.rsplit("/", 1)[-1]] += 1
    # the forged clocks reached the bus, and the launcher ignored them. Its look is lossy, and so is the
    # recorder's for other systems' frames, so the launcher's count is bounded by what was sent, not by the log
    sent = Counter()
    decoder = FrameDecoder()
    for f in datagrams:
        for m in decoder.decode_datagram(f.frame):
            if (m.get_srcSystem(), m.get_srcComponent()) != (1, SIM_COMPID):
                sent[m.get_type()] += 1
    ignored = re.search(r"ignored (\d+) SYSTEM_TIME not from the simulator", stderr)
    assert foreign["SYSTEM_TIME"] > 0 and ignored is not None and 0 < int(ignored.group(1)) <= sent["SYSTEM_TIME"], (
        f"forged SYSTEM_TIME sent: {sent['SYSTEM_TIME']}, on the bus: {foreign['SYSTEM_TIME']}; the launcher said: "
        f"{stderr}"
    )
    check = FrameDecoder()
    good = sum(1 for f in datagrams for m in check.decode_datagram(f.frame) if m.get_srcSystem() != 1)
    print(f"\nfuzz: {N_DATAGRAMS} datagrams in {fire_s:.1f} s wall (t = {t0:.1f}..{t1} s simulated), "
          f"{refused} refused by the kernel; {sum(foreign.values())} foreign frames reached the bus of {good} "
          "well formed, "
          f"{foreign['SYSTEM_TIME']} of them forged SYSTEM_TIME ({ignored.group(1)} counted by the launcher), "
          f"{foreign['COMMAND_LONG']} COMMAND_LONG")  # fmt: skip
    kinds = Counter(" ".join(f.what.split()[:2]) for f in datagrams if f.kind == "request")
    print("  requests fired: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
    refusals = Counter(text for _, text in texts if "refused" in text or "denied" in text)
    print("  the vehicle's refusals (STATUSTEXT): " + ", ".join(f"{t!r} x{n}" for t, n in refusals.most_common(12)))
