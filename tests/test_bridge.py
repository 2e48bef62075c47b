"""The UDP bridge: standard MAVLink tools on one side, the bus on the other."""

import socket
import threading
import time
import uuid

import pytest
from fakes import wait_until

from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    GCS_COMPID,
    GCS_SYSID,
    MAV_AUTOPILOT_GENERIC,
    MAV_AUTOPILOT_INVALID,
    MAV_TYPE_GENERIC,
    MAV_TYPE_HELICOPTER,
    SIM_COMPID,
)
from helisitl.protocol.frames import FrameDecoder, FrameEncoder
from helisitl.testing.clients import free_udp_port
from helisitl.transport.bridge import signing_key, start_bridge
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()
pytestmark = pytest.mark.timeout(60)


def heartbeat(custom_mode: int = 0):
    return mod.MAVLink_heartbeat_message(2, 3, 0, custom_mode, 4, 3)


@pytest.fixture
def buses():
    """The bridge's bus (a process with a Bus, e.g. the autopilot) and another process's."""
    rid, port = f"br-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with (
        Bus(rid, 1, 1, "autopilot", BusConfig.hub(port)) as ap,
        Bus(rid, 2, 1, "other", BusConfig.member(port)) as other,
    ):
        assert other.wait_for_peer("autopilot", timeout=10) is not None
        yield ap, other


def gcs_connection(url: str, key: bytes | None = None):
    conn = dialect.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def recv_heartbeat(conn, custom_mode: int, timeout: float = 10.0):
    """The HEARTBEAT with ``custom_mode`` from ``conn`` (others, e.g. retries, are skipped)."""
    while True:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
        if msg is None or msg.custom_mode == custom_mode:
            return msg


def test_heartbeat_crosses_both_ways_with_a_tool_that_sends_first(buses):
    ap, other = buses
    port = free_udp_port()
    from_gcs = other.subscribe("HEARTBEAT")
    with start_bridge(ap, f"udpin:127.0.0.1:{port}") as bridge:
        gcs = gcs_connection(f"udpout:127.0.0.1:{port}")
        try:
            # the tool speaks first (udpin learns its address from it)
            msg = None
            for _ in range(50):
                gcs.mav.heartbeat_send(6, 8, 0, 77, 0)
                if (msg := from_gcs.recv(timeout=0.2)) is not None:
                    break
            assert msg is not None and msg.custom_mode == 77
            assert (msg.get_srcSystem(), msg.get_srcComponent()) == (GCS_SYSID, GCS_COMPID), "relayed under its own ids"
            # and the vehicle's heartbeat, published by another process, reaches the tool
            assert other.wait_for_subscriber("HEARTBEAT")
            other.publish(heartbeat(42))
            back = recv_heartbeat(gcs, 42)
            assert back is not None and back.get_srcSystem() == 2
            assert bridge.udp_counters.dropped == 0
        finally:
            gcs.close()


def test_heartbeat_reaches_a_tool_that_listens_and_its_answer_comes_back(buses):
    ap, other = buses
    port = free_udp_port()
    tool = gcs_connection(f"udpin:127.0.0.1:{port}")  # like QGroundControl on 14550
    from_tool = other.subscribe("HEARTBEAT")
    try:
        with start_bridge(ap, f"udpout:127.0.0.1:{port}", pattern="HEARTBEAT"):
            assert ap.wait_for_subscriber("HEARTBEAT")
            ap.publish(heartbeat(5))  # the bridge's own process publishes: goes out too
            got = recv_heartbeat(tool, 5)
            assert got is not None and got.get_srcSystem() == 1
            tool.mav.heartbeat_send(6, 8, 0, 9, 0)
            msg = from_tool.recv(timeout=10)
            while msg is not None and msg.get_srcSystem() != GCS_SYSID:
                msg = from_tool.recv(timeout=10)
            assert msg is not None and msg.custom_mode == 9
    finally:
        tool.close()


def test_frames_from_udp_are_not_echoed_back(buses):
    ap, other = buses
    port = free_udp_port()
    with start_bridge(ap, f"udpin:127.0.0.1:{port}") as bridge:
        gcs = gcs_connection(f"udpout:127.0.0.1:{port}")
        sub = other.subscribe("HEARTBEAT")
        try:
            for _ in range(50):
                gcs.mav.heartbeat_send(6, 8, 0, 1, 0)
                if sub.recv(timeout=0.2) is not None:
                    break
            other.publish(heartbeat(2))  # a marker after the tool's frames
            assert recv_heartbeat(gcs, 2) is not None
            assert bridge.sent_to_udp == 1, "only the bus's frame went out, not the tool's own"
        finally:
            gcs.close()


def test_corrupt_datagrams_from_udp_are_counted_and_the_next_good_one_passes(buses):
    ap, other = buses
    port = free_udp_port()
    sub = other.subscribe("HEARTBEAT")
    with start_bridge(ap, f"udpin:127.0.0.1:{port}") as bridge:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool:
            good = FrameEncoder(GCS_SYSID, GCS_COMPID).pack(heartbeat(11))
            flipped = bytearray(good)
            flipped[12] ^= 0x01
            for datagram in (bytes(flipped), good[:-2], b"\xfe\x09garbage!", good):
                tool.sendto(datagram, ("127.0.0.1", port))
            msg = sub.recv(timeout=10)
            assert msg is not None and msg.custom_mode == 11
            c = bridge.udp_counters
            assert (c.frames_ok, c.bad_crc, c.bad_length) == (1, 1, 2)
            assert sub.recv(timeout=0.2) is None


def test_signing_rejects_unsigned_and_wrong_key_frames_and_accepts_signed_ones(buses):
    ap, other = buses
    port = free_udp_port()
    key = signing_key("correct horse battery staple")
    sub = other.subscribe("HEARTBEAT")
    with start_bridge(ap, f"udpin:127.0.0.1:{port}", key="correct horse battery staple") as bridge:
        unsigned = gcs_connection(f"udpout:127.0.0.1:{port}")
        wrong = gcs_connection(f"udpout:127.0.0.1:{port}", key=signing_key("wrong"))
        right = gcs_connection(f"udpout:127.0.0.1:{port}", key=key)
        try:
            unsigned.mav.heartbeat_send(6, 8, 0, 1, 0)
            wrong.mav.heartbeat_send(6, 8, 0, 2, 0)
            for _ in range(50):  # until the bus side is subscribed
                right.mav.heartbeat_send(6, 8, 0, 3, 0)
                if (msg := sub.recv(timeout=0.2)) is not None:
                    break
            assert msg is not None and msg.custom_mode == 3, "only the signed frame got through"
            assert bridge.udp_counters.bad_signature == 2
            # a captured signed frame sent again is a replay
            replayed = FrameEncoder(GCS_SYSID, GCS_COMPID, signing_key=key).pack(heartbeat(4))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                raw.sendto(replayed, ("127.0.0.1", port))
                raw.sendto(replayed, ("127.0.0.1", port))
                right.mav.heartbeat_send(6, 8, 0, 5, 0)
                assert [sub.recv(timeout=10).custom_mode for _ in range(2)] == [4, 5]
            assert bridge.udp_counters.bad_signature == 3
            assert sub.recv(timeout=0.2) is None

            # outgoing frames are signed with the key, keeping their source ids
            other.publish(heartbeat(42))
            got = recv_heartbeat(right, 42)
            assert got is not None and got.get_signed() and got.get_srcSystem() == 2
            assert right.mav.signing.goodsig_count >= 1
            frame = bytes(got.get_msgbuf())
            assert FrameDecoder(signing_key=key).decode(frame) is not None
            assert FrameDecoder(signing_key=signing_key("wrong")).decode(frame) is None
        finally:
            for conn in (unsigned, wrong, right):
                conn.close()


def test_signing_keys_come_from_hex_raw_bytes_or_a_passphrase():
    raw = bytes(range(32))
    assert signing_key(raw) == raw
    assert signing_key(raw.hex()) == raw
    assert len(signing_key("passphrase")) == 32 and signing_key("passphrase") != signing_key("other")
    with pytest.raises(ValueError):
        signing_key(b"short")


def test_only_udp_endpoints_are_accepted(buses):
    ap, _ = buses
    with pytest.raises(ValueError):
        start_bridge(ap, "tcp:127.0.0.1:5760")


@pytest.fixture
def vehicle_buses():
    """The bridge's bus (the launcher's) and the vehicle's two processes: its autopilot and its simulator."""
    rid, port = f"br-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with (
        Bus(rid, GCS_SYSID, GCS_COMPID, "launcher", BusConfig.hub(port)) as hub,
        Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", BusConfig.member(port)) as autopilot,
        Bus(rid, 1, SIM_COMPID, "sim", BusConfig.member(port)) as sim,
    ):
        for peer in (autopilot, sim):
            assert peer.wait_for_peer("launcher", timeout=10) is not None
        yield hub, autopilot, sim


def vehicle_heartbeat(custom_mode: int):
    return mod.MAVLink_heartbeat_message(MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_GENERIC, 0, custom_mode, 4, 3)


def sim_heartbeat(custom_mode: int):
    return mod.MAVLink_heartbeat_message(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, custom_mode, 4, 3)


def heartbeats_received(sock, until_mode: int, timeout: float = 10.0) -> list[tuple[int, int]]:
    """(component, custom_mode) of every HEARTBEAT ``sock`` receives, until one with ``until_mode``."""
    decoder = FrameDecoder()
    got, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            datagram = sock.recv(65535)
        except TimeoutError:
            continue
        for msg in decoder.decode_datagram(datagram):
            if msg.get_type() == "HEARTBEAT":
                got.append((msg.get_srcComponent(), msg.custom_mode))
                if msg.custom_mode == until_mode:
                    return got
    raise AssertionError(f"no HEARTBEAT with custom mode {until_mode} within {timeout} s; got {got}")


def test_a_new_client_is_greeted_with_the_autopilots_heartbeat_before_the_simulators(vehicle_buses):
    hub, autopilot, sim = vehicle_buses
    port = free_udp_port()
    hello = FrameEncoder(GCS_SYSID, GCS_COMPID).pack(heartbeat(0))
    with start_bridge(hub, f"udpin:127.0.0.1:{port}"), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as first:
        assert autopilot.wait_for_subscriber("HEARTBEAT") and sim.wait_for_subscriber("HEARTBEAT")
        first.settimeout(0.2)
        first.sendto(hello, ("127.0.0.1", port))
        time.sleep(0.2)  # the first client is in the table
        autopilot.publish(vehicle_heartbeat(3))  # the autopilot's 1 Hz HEARTBEAT, once: the bridge has the latest
        assert heartbeats_received(first, until_mode=3) == [(AUTOPILOT_COMPID, 3)]
        stop = threading.Event()
        beating = threading.Thread(target=beat_until, args=(sim, stop), daemon=True)
        beating.start()  # the simulator beats flat out while the clients come
        try:
            for _ in range(5):  # each a new client, arriving amid the simulator's HEARTBEATs
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool:
                    tool.settimeout(0.2)
                    tool.sendto(hello, ("127.0.0.1", port))
                    got = heartbeats_received(tool, until_mode=SIM_MARK)
                    assert got[0] == (AUTOPILOT_COMPID, 3), f"first HEARTBEATs received: {got[:3]}"
        finally:
            stop.set()
            beating.join()


def test_a_client_gets_no_simulator_heartbeat_until_the_autopilot_has_beaten(vehicle_buses):
    hub, autopilot, sim = vehicle_buses
    port = free_udp_port()
    hello = FrameEncoder(GCS_SYSID, GCS_COMPID).pack(heartbeat(0))
    with (
        start_bridge(hub, f"udpin:127.0.0.1:{port}") as bridge,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool,
    ):
        tool.settimeout(0.2)
        assert sim.wait_for_subscriber("HEARTBEAT") and autopilot.wait_for_subscriber("HEARTBEAT")
        tool.sendto(hello, ("127.0.0.1", port))
        assert wait_until(lambda: len(bridge.clients()) == 1)
        for k in range(20):  # the simulator beats before the autopilot does: nothing of it goes out
            sim.publish(sim_heartbeat(100 + k))
            time.sleep(0.01)
        assert wait_until(lambda: bridge.bus_counters.frames_ok >= 20)  # the bridge has had them all
        autopilot.publish(vehicle_heartbeat(3))
        got = heartbeats_received(tool, until_mode=3)
        assert got == [(AUTOPILOT_COMPID, 3)], "a simulator HEARTBEAT went out before the autopilot's"
        sim.publish(sim_heartbeat(SIM_MARK))  # and once the autopilot's has gone out, the simulator's follow
        assert heartbeats_received(tool, until_mode=SIM_MARK) == [(SIM_COMPID, SIM_MARK)]


SIM_MARK = 77


def beat_until(bus, stop: threading.Event) -> None:
    while not stop.is_set():
        bus.publish(sim_heartbeat(SIM_MARK))
        time.sleep(0.002)


def test_one_senders_frames_reach_a_client_in_the_order_it_sent_them_across_names(vehicle_buses):
    hub, autopilot, _ = vehicle_buses
    port = free_udp_port()
    with start_bridge(hub, f"udpin:127.0.0.1:{port}"), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool:
        tool.settimeout(0.2)
        tool.sendto(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(heartbeat(0)), ("127.0.0.1", port))
        assert autopilot.wait_for_subscriber("MISSION_CURRENT") and autopilot.wait_for_subscriber(
            "MISSION_ITEM_REACHED"
        )
        time.sleep(0.2)  # the tool is a client
        sent = []
        for seq in range(100):  # an item reached, then the progress it makes (names in reverse alphabetical order)
            autopilot.publish(mod.MAVLink_mission_item_reached_message(seq))
            autopilot.publish(mod.MAVLink_mission_current_message(seq + 1, 101, 2, 0))
            sent += [("MISSION_ITEM_REACHED", seq), ("MISSION_CURRENT", seq + 1)]
        decoder, got = FrameDecoder(), []
        deadline = time.monotonic() + 10.0
        while len(got) < len(sent) and time.monotonic() < deadline:
            try:
                datagram = tool.recv(65535)
            except TimeoutError:
                continue
            got += [(m.get_type(), m.seq) for m in decoder.decode_datagram(datagram) if m.get_type() != "HEARTBEAT"]
        assert got == sent
