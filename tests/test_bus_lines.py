"""The zenoh bus within one process (two sessions linked over loopback): the private lockstep line, and log
lines as JSON. The rest of the bus's behaviour is in test_bus.py."""

import dataclasses
import json
import threading
import time

import pytest

from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameEncoder
from helisitl.transport.bus import Bus, BusConfig, run_key

mod = dialect.load()
pytestmark = pytest.mark.timeout(90)


def heartbeat(custom_mode: int):
    return mod.MAVLink_heartbeat_message(4, 8, 0, custom_mode, 0, 3)


def ctrl_pos(k: int):
    return mod.MAVLink_heli_ctrl_pos_message(k, *([[0.0, 0.0, float(k)]] * 14), 1.0)


def test_the_lockstep_line_reaches_its_peer_and_no_one_on_the_run_tree(bus_pair):
    a, b = bus_pair
    answers = b.subscribe_values("HEARTBEAT", lockstep=True, source="1/1")
    tree = b.subscribe_frames(run_key(b.run_id), absolute=True)
    assert a.open_line_to_peer(30)  # the second line waits for the first's announcement, as heli-sim does
    put = a.lockstep_publisher("HEARTBEAT")
    frame = FrameEncoder(1, 1).pack(heartbeat(7))
    deadline = time.monotonic() + 30  # the line links after the main session; slow on a loaded machine
    got = None
    while got is None and time.monotonic() < deadline:  # until the peer's subscription is matched
        put(frame)
        got = answers.wait(0.2)
    assert got is not None and got[0] == 7  # custom_mode: first in wire order
    assert tree.recv(timeout=0.3) is None


def test_a_stalled_reader_of_the_lockstep_line_on_an_ordinary_session_never_blocks_its_sender(bus_pair):
    """The line's sessions use zenoh's low-latency transport, which has no congestion control (module doc);
    any other party's link to them is the normal transport, so a reader that stops reading is dropped for.

    What such a reader holds is its channel (``capacity``), one sample in zenoh's hand and the link's socket
    buffers (measured: ~17,000 frames of 192 bytes, ~3.3 MB of loopback TCP), which flow in as soon as it reads
    again; the flood beyond that is dropped at the sender. So the bound asserted is that the reader gets the
    oldest frames in order and far fewer than were sent, not a count that races the socket's delivery."""
    a, b = bus_pair
    hub_port = int(a.config.listen[0].rsplit(":", 1)[1])
    ordinary = dataclasses.replace(BusConfig.member(hub_port), lockstep_lowlatency=False)
    flood = 120_000  # ~23 MB: several times the stalled reader's channel and socket buffers
    with Bus(a.run_id, 3, 1, "staller", ordinary) as c:
        stalled = c.subscribe_values("HELI_CTRL_POS", lockstep=True, source="1/1", capacity=4)  # not read yet
        peer = b.subscribe_values("HELI_CTRL_POS", lockstep=True, source="1/1", capacity=1 << 16)
        assert a.open_line_to_peer(30)  # (b's line announced first)
        put = a.lockstep_publisher("HELI_CTRL_POS")
        encoder = FrameEncoder(1, 1)
        deadline = time.monotonic() + 30
        while peer.wait(0.2) is None and time.monotonic() < deadline:
            put(encoder.pack(ctrl_pos(0)))  # until both subscriptions are matched
        frames = [encoder.pack(ctrl_pos(k)) for k in range(1, flood + 1)]
        done = threading.Event()

        def send_all():
            for frame in frames:
                put(frame)
            done.set()

        threading.Thread(target=send_all, daemon=True).start()
        got = 0
        while not done.is_set() and time.monotonic() < deadline + 60:
            got += peer.wait(0.5) is not None
        assert done.is_set(), "the lockstep sender was blocked by a reader that stopped reading"
        assert got > 0
        held = []  # the reader reads again: what the channel, zenoh and the socket kept for it
        quiet_until = time.monotonic() + 1.0
        while time.monotonic() < quiet_until:
            if (message := stalled.try_recv()) is not None:
                held.append(message[0])
                quiet_until = time.monotonic() + 1.0
    assert held and held == sorted(held) and held[0] <= 1, held[:8]  # the oldest, in order (FIFO)
    assert len(held) < flood // 2, len(held)  # the rest was dropped for it at the sender, not queued


def test_log_lines_travel_as_json(bus_pair):
    a, b = bus_pair
    logs = b.subscribe_frames("log/*")
    got = None
    for _ in range(100):  # until the subscription has reached a
        a.log("armed", time_usec=1500)
        if (got := logs.recv(timeout=0.1)) is not None:
            break
    assert got is not None
    record = json.loads(got.frame)
    assert record["message"] == "armed" and record["time_usec"] == 1500 and record["name"] == "a"
    assert record["level"] == 2
