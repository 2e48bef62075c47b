"""Hostile input, the transport: the bridge, signing, exposure, bounded queues, liveliness keys.

Each test names the finding it covers and fails without the check it tests."""

import socket
import time
import uuid

import pytest
import zenoh
from fakes import wait_until

from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, GCS_COMPID, GCS_SYSID, SIM_COMPID
from helisitl.run import cli
from helisitl.testing.clients import free_udp_port
from helisitl.transport import bus as busmod
from helisitl.transport.bridge import signing_key, start_bridge
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()
pytestmark = pytest.mark.timeout(60)


def heartbeat(custom_mode: int = 0):
    return mod.MAVLink_heartbeat_message(6, 8, 0, custom_mode, 4, 3)


def packed(msg, sysid: int, compid: int, key: bytes | None = None) -> bytes:
    mav = dialect.new_mav(sysid, compid)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return bytes(msg.pack(mav))


@pytest.fixture
def buses():
    """The launcher's bus (the bridge's, a ground station) and the vehicle's."""
    rid, port = f"ht-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with (
        Bus(rid, GCS_SYSID, GCS_COMPID, "launcher", BusConfig.hub(port)) as hub,
        Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", BusConfig.member(port)) as vehicle,
    ):
        assert vehicle.wait_for_peer("launcher", timeout=10) is not None
        yield hub, vehicle


# -- finding 1: the bridge republished UDP frames under whatever ids they claimed ------------------


def test_the_bridge_drops_udp_frames_that_claim_the_vehicles_ids_and_counts_them(buses):
    hub, vehicle = buses
    port = free_udp_port()
    as_vehicle = vehicle.subscribe("1/*/mav/*", remote_only=True)  # anything speaking as system 1
    from_gcs = vehicle.subscribe(f"{GCS_SYSID}/*/mav/HEARTBEAT")
    with start_bridge(hub, f"udpin:127.0.0.1:{port}") as bridge, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        forged = [
            packed(heartbeat(1), 1, AUTOPILOT_COMPID),  # the autopilot
            packed(mod.MAVLink_hil_actuator_controls_message(1, [0.5] * 16, 1, 0), 1, SIM_COMPID),  # the simulator
            packed(heartbeat(2), 1, 42),  # any other component of the vehicle
        ]
        for frame in forged:
            s.sendto(frame, ("127.0.0.1", port))
        s.sendto(packed(heartbeat(7), GCS_SYSID, GCS_COMPID), ("127.0.0.1", port))  # a real ground station
        assert from_gcs.recv(timeout=5.0).custom_mode == 7  # sent after the forged ones: they had their chance
        assert wait_until(lambda: bridge.spoofed == 3)
        assert as_vehicle.recv(timeout=0.5) is None
        assert bridge.sent_to_bus == 1


# -- finding 2: signing for `heli-sitl run --udp`; refused senders get nothing ---------------------


def test_heli_sitl_run_takes_a_udp_signing_key_from_a_file_or_a_passphrase(tmp_path):
    parser = cli.build_parser()
    key = bytes(range(32))
    (tmp_path / "hex.key").write_text(key.hex() + "\n")
    (tmp_path / "raw.key").write_bytes(key)
    for name in ("hex.key", "raw.key"):
        a = parser.parse_args(["run", "--udp", "udpin:127.0.0.1:14550", "--udp-key-file", str(tmp_path / name)])
        assert cli.udp_signing_key(a) == key
    a = parser.parse_args(["run", "--udp", "udpin:127.0.0.1:14550", "--udp-passphrase", "correct horse"])
    assert cli.udp_signing_key(a) == signing_key("correct horse")
    assert cli.udp_signing_key(parser.parse_args(["run"])) is None  # off by default


def test_with_signing_on_refused_senders_receive_nothing_and_are_not_clients(buses):
    hub, vehicle = buses
    key, other_key = signing_key("run key"), signing_key("another key")
    port = free_udp_port()
    with start_bridge(hub, f"udpin:127.0.0.1:{port}", key=key) as bridge:
        socks = {name: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for name in ("signed", "unsigned", "wrong")}
        try:
            for s in socks.values():
                s.settimeout(0.2)
            socks["signed"].sendto(packed(heartbeat(1), GCS_SYSID, GCS_COMPID, key), ("127.0.0.1", port))
            socks["unsigned"].sendto(packed(heartbeat(2), GCS_SYSID, 191), ("127.0.0.1", port))
            socks["wrong"].sendto(packed(heartbeat(3), GCS_SYSID, 192, other_key), ("127.0.0.1", port))
            assert wait_until(lambda: bridge.counters.bad_signature == 2 and len(bridge.clients()) == 1)
            assert [a[1] for a in bridge.clients()] == [socks["signed"].getsockname()[1]]
            for k in range(20):  # the vehicle's telemetry, for 1 s
                vehicle.publish(heartbeat(100 + k))
                time.sleep(0.05)
            got = {}
            for name, s in socks.items():
                got[name] = 0
                try:
                    while s.recv(65535):
                        got[name] += 1
                except TimeoutError:
                    pass
            assert got["signed"] >= 10 and got["unsigned"] == 0 and got["wrong"] == 0, got
        finally:
            for s in socks.values():
                s.close()


# -- verified (earlier work): the bridge's client set is locked and expires ------------------------


def test_many_short_lived_clients_neither_kill_the_send_thread_nor_stay_forever(buses):
    hub, vehicle = buses
    port = free_udp_port()
    with (
        start_bridge(hub, f"udpin:127.0.0.1:{port}", client_timeout=0.5) as bridge,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as keeper,
    ):
        keeper.settimeout(0.5)
        for k in range(60):  # 60 addresses, each heard once, while telemetry flows out (main died after 17)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(packed(heartbeat(k), GCS_SYSID, GCS_COMPID), ("127.0.0.1", port))
            keeper.sendto(packed(heartbeat(k), GCS_SYSID, GCS_COMPID), ("127.0.0.1", port))
            vehicle.publish(heartbeat(1000 + k))
        assert all(t.is_alive() for t in bridge._threads)
        assert wait_until(lambda: bridge.clients() == [], timeout=5.0)  # all silent now: expired
        keeper.sendto(packed(heartbeat(0), GCS_SYSID, GCS_COMPID), ("127.0.0.1", port))
        assert wait_until(lambda: len(bridge.clients()) == 1)
        vehicle.publish(heartbeat(4242))
        deadline = time.monotonic() + 5.0
        seen = set()
        while 4242 not in seen and time.monotonic() < deadline:
            try:
                seen.add(mod.MAVLink(None).decode(bytearray(keeper.recv(65535))).custom_mode)
            except (TimeoutError, Exception):  # noqa: BLE001 - other frames, or none yet
                vehicle.publish(heartbeat(4242))
        assert 4242 in seen  # the send thread is still serving


# -- finding 3: no listening beyond loopback without authentication unless asked -------------------


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.10:7447"])
def test_listening_beyond_loopback_without_authentication_is_refused_unless_explicit(endpoint):
    with pytest.raises(ValueError, match="beyond loopback without authentication"):
        BusConfig(listen=(endpoint,)).zenoh_config()
    BusConfig(listen=(endpoint,), insecure=True).zenoh_config()  # explicitly asked for
    BusConfig(listen=(endpoint,), user="u", password="p", auth_dictionary="/dev/null").zenoh_config()
    mtls = (("root_ca_certificate", "ca.pem"), ("enable_mtls", "true"))
    BusConfig(listen=(endpoint.replace("tcp/", "tls/"),), tls=mtls).zenoh_config()
    with pytest.raises(ValueError):  # TLS without client certificates authenticates nobody
        BusConfig(listen=(endpoint.replace("tcp/", "tls/"),), tls=(("root_ca_certificate", "ca.pem"),)).zenoh_config()
    BusConfig(listen=("tcp/127.0.0.1:0", "tcp/[::1]:0", "tcp/localhost:7447")).zenoh_config()  # loopback: fine


def test_the_command_line_refuses_an_open_listen_endpoint_and_passes_the_explicit_flag_on():
    import argparse

    parser = argparse.ArgumentParser()
    busmod.add_bus_arguments(parser)
    with pytest.raises(ValueError, match="--bus-insecure"):
        busmod.config_from_args(parser.parse_args(["--listen", "tcp/0.0.0.0:7447"]))
    config = busmod.config_from_args(parser.parse_args(["--listen", "tcp/0.0.0.0:7447", "--bus-insecure"]))
    assert config.insecure and busmod.config_from_args(parser.parse_args(config.to_args())) == config


def test_user_password_authentication_keeps_out_a_peer_without_the_password(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("alice:secret\n")
    rid, port = f"au-{uuid.uuid4().hex[:8]}", free_tcp_port()
    auth = {"user": "alice", "auth_dictionary": str(users)}
    hub_config = BusConfig(listen=(f"tcp/127.0.0.1:{port}",), password="secret", **auth)
    with Bus(rid, 1, 1, "hub", hub_config) as hub:
        with Bus(rid, 2, 1, "friend", BusConfig(connect=(busmod.loopback(port),), password="secret", **auth)) as ok:
            assert ok.wait_for_peer("hub", timeout=10) is not None
        wrong = BusConfig(connect=(busmod.loopback(port),), password="guess", **auth)
        assert not _joins(rid, wrong, "hub"), "a peer with the wrong password saw the hub"
        assert not _joins(rid, BusConfig.member(port), "hub"), "a peer without any password saw the hub"
        assert {p.name for p in hub.peers()} <= {"hub", "friend"}


def _joins(run_id: str, config: BusConfig, name: str, timeout: float = 5.0) -> bool:
    """Whether a peer with ``config`` sees the process ``name`` of the run within ``timeout`` s; one whose
    session zenoh refuses to open (a ZError, and only that) is kept out too. A friend sees the hub in
    well under a second, so 5 s without it is a refusal, not a slow link."""
    try:
        bus = Bus(run_id, 3, 1, "intruder", config)
    except zenoh.ZError:
        return False
    with bus:
        return bus.wait_for_peer(name, timeout=timeout) is not None


# -- finding 5: a bounded subscription stays bounded after its first recv(timeout) -----------------


@pytest.mark.parametrize("lossy", [True, False])
def test_a_subscription_waited_on_with_a_timeout_still_holds_at_most_its_capacity(buses, lossy):
    hub, vehicle = buses
    capacity = 8
    sub = hub.subscribe(f"1/{AUTOPILOT_COMPID}/mav/HEARTBEAT", capacity=capacity, lossy=lossy)
    assert sub.recv(timeout=0.05) is None  # the first timed wait starts the relay thread (main: unbounded)
    for k in range(500):
        vehicle.publish(heartbeat(k))
    time.sleep(1.0)
    got = sub.drain()
    assert 0 < len(got) <= 2 * capacity + 1, len(got)
    if lossy:
        assert got[-1].custom_mode == 499  # a lossy one keeps the newest
    else:
        assert [m.custom_mode for m in got] == list(range(len(got)))  # a FIFO keeps the oldest, in order


# -- finding 6: a liveliness key with a non-integer id must not crash watch_peers ------------------


def test_a_liveliness_token_with_a_non_integer_id_is_skipped_by_every_watcher(buses):
    hub, vehicle = buses
    tokens = [
        vehicle.session.liveliness().declare_token(f"heli/{hub.run_id}/alive/{a}/{b}/evil")
        for a, b in (("x", "1"), ("1", "1e3"), ("999", "1"))
    ]
    try:
        assert busmod.Peer.from_key(f"heli/{hub.run_id}/alive/x/1/evil") is None
        with hub.watch_peers() as watch:
            names = set()
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and "autopilot" not in names:
                event = watch.recv(0.5)  # main: ValueError from int("x")
                if event is not None:
                    names.add(event.peer.name)
            assert "autopilot" in names and "evil" not in names
            time.sleep(0.3)
            while watch.recv(0.1) is not None:
                pass
            assert watch.malformed == 3
        assert {p.name for p in hub.peers()} == {"launcher", "autopilot"}
        assert hub.wait_for_peer("autopilot", timeout=2) is not None  # the launcher's wait
    finally:
        for token in tokens:
            token.undeclare()


# -- finding 2 (bus): signing on the bus, a key per run, off by default --------------------------


def test_with_a_run_key_the_bus_refuses_frames_not_signed_with_it(tmp_path):
    import dataclasses

    from helisitl.protocol.frames import FrameEncoder

    key = bytes(range(32))
    rid, port = f"sg-{uuid.uuid4().hex[:8]}", free_tcp_port()
    keyed = dataclasses.replace(BusConfig.hub(port), signing_key=key)
    with (
        Bus(rid, 1, SIM_COMPID, "sim", keyed) as sim,
        Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", dataclasses.replace(BusConfig.member(port), signing_key=key)) as ap,
        Bus(rid, 66, 1, "intruder", BusConfig.member(port)) as intruder,
    ):
        assert ap.wait_for_peer("intruder", timeout=10) is not None and ap.wait_for_peer("sim", timeout=10)
        controls = sim.subscribe_values("HIL_ACTUATOR_CONTROLS", source=f"1/{AUTOPILOT_COMPID}")
        beats = sim.subscribe("HEARTBEAT")
        for bus, name in ((ap, "HIL_ACTUATOR_CONTROLS"), (ap, "HEARTBEAT"), (intruder, "HEARTBEAT")):
            assert bus.wait_for_subscriber(name, timeout=10)
        time.sleep(0.5)  # the intruder learns of the subscription on the vehicle's key as well
        forged = FrameEncoder(1, AUTOPILOT_COMPID).pack(mod.MAVLink_hil_actuator_controls_message(5, [9.0] * 16, 1, 0))
        intruder.publish_frame("HIL_ACTUATOR_CONTROLS", forged, sysid=1, compid=AUTOPILOT_COMPID)
        intruder.publish(heartbeat(66))
        put, pack = ap.frame_publisher("HIL_ACTUATOR_CONTROLS"), ap.packer("HIL_ACTUATOR_CONTROLS")
        put(pack([7, 0, *([0.25] * 16), 1]))  # the hot path: packed unsigned, signed on the way out
        ap.publish(heartbeat(1))
        got = controls.wait(5.0)
        assert got is not None and got[0] == 7 and got[2] == 0.25, controls.counters  # time_usec, flags, controls[0]
        assert beats.recv(timeout=5.0).custom_mode == 1 and beats.recv(timeout=0.5) is None
        assert controls.try_recv() is None
        assert controls.counters.bad_signature == 1 and beats.counters.bad_signature == 1
    assert BusConfig().signing_key is None  # off by default


def test_the_launcher_hands_its_children_the_run_key_in_the_environment_only(monkeypatch):
    import argparse

    parser = argparse.ArgumentParser()
    busmod.add_bus_arguments(parser)
    assert busmod.config_from_args(parser.parse_args([])).signing_key is None
    monkeypatch.setenv(busmod.SIGNING_KEY_ENV, bytes(range(32)).hex())
    config = busmod.config_from_args(parser.parse_args([]))
    assert config.signing_key == bytes(range(32)) and bytes(range(32)).hex() not in " ".join(config.to_args())
    monkeypatch.setenv(busmod.SIGNING_KEY_ENV, "abc")
    with pytest.raises(ValueError):
        busmod.config_from_args(parser.parse_args([]))
    assert cli.build_parser().parse_args(["run", "--bus-signing"]).bus_signing
