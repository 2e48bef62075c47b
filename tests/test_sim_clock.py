"""Only the simulator moves any clock: the gcs Vehicle (and so heli-gcs and the pytest plugin's waits)
and the launcher's progress clock take simulated time from the simulator's own SYSTEM_TIME
(``<sysid>/<SIM_COMPID>``), ignore every other one and count it. On two buses of one run, no processes."""

import time
import uuid

import pytest

from gcs import Vehicle
from gcs.transport import BusTransport, SimulatorClock
from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, GCS_COMPID, GCS_SYSID, SIM_COMPID
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

FORGED_US = 4_010_126_628_201_134  # the forged SYSTEM_TIME of the fuzzer run that stopped a flight
mod = dialect.load()


def system_time(t_us: int, sysid: int, compid: int):
    msg = mod.MAVLink_system_time_message(t_us, 0)
    frame = bytes(msg.pack(mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)))
    return msg, frame


@pytest.fixture
def hub_and_vehicle():
    """The station's bus (the hub) and the vehicle's system 1 (whose compid each publish sets)."""
    rid, port = f"clk-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, GCS_SYSID, GCS_COMPID, "hub", BusConfig.hub(port)) as hub, \
            Bus(rid, 1, SIM_COMPID, "vehicle", BusConfig.member(port)) as vehicle:  # fmt: skip
        assert vehicle.wait_for_peer("hub", timeout=10) is not None
        yield hub, vehicle


def publish_clocks(bus: Bus, stamps) -> None:
    """SYSTEM_TIME frames under the keys (sysid, compid) of ``stamps``: [(t_us, sysid, compid)]."""
    for t_us, sysid, compid in stamps:
        bus.publish_frame("SYSTEM_TIME", system_time(t_us, sysid, compid)[1], sysid=sysid, compid=compid)


FORGERIES = [(FORGED_US, 1, AUTOPILOT_COMPID), (FORGED_US, 77, 1), (FORGED_US, GCS_SYSID, GCS_COMPID),
             (FORGED_US, 2, SIM_COMPID)]  # fmt: skip


def poll_until(vehicle: Vehicle, done, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        vehicle.pump()
        if done(vehicle):
            return
        time.sleep(0.01)
    raise AssertionError(f"not reached in {timeout} s: time {vehicle.time()}, ignored {vehicle.ignored_clock}")


def test_the_vehicle_on_the_bus_takes_its_clock_from_the_simulators_key_only(hub_and_vehicle):
    hub, vehicle = hub_and_vehicle
    v = Vehicle(BusTransport(hub))
    try:
        assert hub.wait_for_subscriber("SYSTEM_TIME", timeout=10)
        time.sleep(0.5)  # every subscription of the transport matched (they are declared together)
        publish_clocks(vehicle, [(1_000_000, 1, SIM_COMPID), *FORGERIES, (1_020_000, 1, SIM_COMPID)])
        poll_until(v, lambda x: x.time() == 1.02 and x.ignored_clock == len(FORGERIES))
        publish_clocks(vehicle, FORGERIES)
        poll_until(v, lambda x: x.ignored_clock == 2 * len(FORGERIES))
        assert v.time() == 1.02 and v.last["SYSTEM_TIME"].time_unix_usec == 1_020_000
    finally:
        v.close()


class FakeTransport:
    """What a mavutil connection (UDP) hands over: frames with their own source ids, no keys."""

    def __init__(self):
        self.mav = mod.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.inbox = []

    def poll(self):
        out, self.inbox = self.inbox, []
        return out

    def send(self, msg):
        pass

    def close(self):
        pass


def decoded(msg, sysid, compid):
    return mod.MAVLink(None).decode(bytearray(msg.pack(mod.MAVLink(None, srcSystem=sysid, srcComponent=compid))))


def test_over_udp_the_vehicle_ignores_and_counts_every_system_time_not_from_the_simulator():
    transport = FakeTransport()
    v = Vehicle(transport)
    transport.inbox = [decoded(system_time(t, s, c)[0], s, c) for t, s, c in
                       [(2_000_000, 1, SIM_COMPID), *FORGERIES]]  # fmt: skip
    # telemetry stamps are the autopilot's: they move no clock either
    transport.inbox.append(decoded(mod.MAVLink_attitude_message(9_000_000, 0, 0, 0, 0, 0, 0), 1, AUTOPILOT_COMPID))
    v.pump()
    assert v.time() == 2.0 and v.ignored_clock == len(FORGERIES)
    assert "ignored_system_time=4" in _status_tail(v)


def _status_tail(v: Vehicle) -> str:
    """The end of heli-gcs status's line, which needs a position and a heartbeat first."""
    v.last["LOCAL_POSITION_NED"] = decoded(mod.MAVLink_local_position_ned_message(0, 0, 0, -10, 0, 0, 0), 1, 1)
    v.last["HEARTBEAT"] = decoded(mod.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3), 1, 1)
    return v.telemetry.status_line().rsplit(")", 1)[-1]


def test_the_launchers_clock_reads_the_simulators_key_and_counts_the_others(hub_and_vehicle):
    hub, vehicle = hub_and_vehicle
    clock = SimulatorClock(hub, 1)  # the launcher's progress clock
    try:
        assert hub.wait_for_subscriber("SYSTEM_TIME", timeout=10)
        time.sleep(0.5)
        publish_clocks(vehicle, [*FORGERIES, (3_000_000, 1, SIM_COMPID), *FORGERIES])
        seen, deadline = [], time.monotonic() + 10
        while (not seen or clock.ignored < 2 * len(FORGERIES)) and time.monotonic() < deadline:
            seen += [m.time_unix_usec for m in clock.drain()]
            time.sleep(0.01)
        assert seen == [3_000_000] and clock.ignored == 2 * len(FORGERIES)
    finally:
        clock.close()
