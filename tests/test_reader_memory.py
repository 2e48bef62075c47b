"""A telemetry reader left attached (``heli-gcs watch``: a Vehicle with the controller's HELI_CTRL_POS) holds no
backlog of the controller's stream: a poll late by seconds decodes the newest frame only. It used to decode every
frame waiting (up to 1024 a poll, ~3.4 MB of objects at once), and each longer backlog left its resident memory a
step higher (bench/soak.py's ``reader``: +5 MB over an hour). RSS under load is too noisy to bound here; what
caused it, the messages and the Python memory one poll takes, is bounded instead (tracemalloc)."""

import time
import tracemalloc

import pytest

from gcs.transport import BusTransport
from gcs.vehicle import Vehicle
from helisitl.protocol import dialect

pytestmark = pytest.mark.timeout(120)

mod = dialect.load()
CONTROL_DT_US = 4000  # the hover's control rate, 250 Hz: the autopilot batches these frames 24 to a sample
LATE_FRAMES = 2400  # ~10 simulated s of the stream arrive between two polls (a reader late on a loaded machine)
ROUNDS = 10  # ~100 simulated s in all, 24,000 frames
POLL_PEAK_BYTES = 256 * 1024  # unfixed: the first poll after each late stretch peaked at ~3.5 MB (1024 decoded)


def publish_late_stretch(autopilot, batch, pack, first_step: int) -> int:
    """LATE_FRAMES control steps of HELI_CTRL_POS as the autopilot batches them, then a HEARTBEAT after them on
    the same link (zenoh hands one link's samples over in order: once it is in, so is the stream before it)."""
    for k in range(first_step, first_step + LATE_FRAMES):
        t_us = k * CONTROL_DT_US
        batch.add(pack((t_us, *[0.0, 0.0, float(k)] * 14, 1.0)), t_us)
        if k % 240 == 0:
            time.sleep(0.002)  # paced: zenoh drops for a reader whose link queue is full (DROP congestion)
    batch.flush()
    autopilot.publish(mod.MAVLink_heartbeat_message(4, 8, 0, 0, 0, 3))
    return (first_step + LATE_FRAMES - 1) * CONTROL_DT_US


def test_a_late_poll_decodes_the_newest_controller_frame_only(bus_pair):
    autopilot, station_bus = bus_pair  # the autopilot is system 1, component 1, as the reader expects
    reader = Vehicle(BusTransport(station_bus, extra=("HELI_CTRL_POS",)))
    marker = station_bus.subscribe_frames("1/1/mav/HEARTBEAT")
    deadline = time.monotonic() + 10
    while not autopilot.wait_for_subscriber("HELI_CTRL_POS", timeout=0.1) and time.monotonic() < deadline:
        pass
    batch, pack = autopilot.batcher("HELI_CTRL_POS"), autopilot.packer("HELI_CTRL_POS")
    tracemalloc.start()
    try:
        decoded, peaks, newest = [], [], []
        for r in range(ROUNDS):
            last_us = publish_late_stretch(autopilot, batch, pack, r * LATE_FRAMES)
            assert marker.recv(timeout=10) is not None, "the stream did not arrive"
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            msgs = reader.pump()
            peaks.append(tracemalloc.get_traced_memory()[1] - before)
            decoded.append(sum(m.get_type() == "HELI_CTRL_POS" for m in msgs))
            del msgs
            newest.append((reader.telemetry.controller().time_usec, last_us))
    finally:
        tracemalloc.stop()
    assert decoded == [1] * ROUNDS, f"HELI_CTRL_POS decoded per late poll: {decoded}"
    assert max(peaks) < POLL_PEAK_BYTES, f"one late poll took {max(peaks) / 1024:.0f} kB (peaks {peaks})"
    assert all(got == sent for got, sent in newest), newest  # the one decoded is the newest
    assert reader.transport._telemetry[-1].skipped > 0 and reader.transport._telemetry[-1].counters.bad_crc == 0
