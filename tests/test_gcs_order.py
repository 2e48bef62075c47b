"""The ground station's side of a MAVLink microservice: the gcs Vehicle on the bus hands over one sender's
messages in the order it sent them, across message names (two buses of one run, no processes)."""

import time
import uuid

from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, GCS_COMPID, GCS_SYSID
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()


def test_the_vehicle_polls_an_autopilots_acks_counts_and_requests_in_the_order_they_were_sent():
    rid, port = f"ord-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, GCS_SYSID, GCS_COMPID, "hub", BusConfig.hub(port)) as hub, \
            Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", BusConfig.member(port)) as autopilot:  # fmt: skip
        assert autopilot.wait_for_peer("hub", timeout=10) is not None
        v = Vehicle(BusTransport(hub))
        try:
            # each name's publisher matched first: a put before its route is known goes nowhere (CI lost 32 so)
            assert all(autopilot.wait_for_subscriber(name, timeout=10)
                       for name in ("MISSION_ACK", "MISSION_COUNT", "MISSION_REQUEST_INT"))  # fmt: skip
            sent = []
            for k in range(600):
                if k % 3 == 0:
                    autopilot.publish(mod.MAVLink_mission_ack_message(GCS_SYSID, GCS_COMPID, 0, 0))
                    sent.append(("MISSION_ACK", k))
                elif k % 3 == 1:
                    autopilot.publish(mod.MAVLink_mission_count_message(GCS_SYSID, GCS_COMPID, k, 0))
                    sent.append(("MISSION_COUNT", k))
                else:
                    autopilot.publish(mod.MAVLink_mission_request_int_message(GCS_SYSID, GCS_COMPID, k, 0))
                    sent.append(("MISSION_REQUEST_INT", k))
                autopilot.publish(mod.MAVLink_hil_actuator_controls_message(k, (0.0,) * 16, 0, 0))  # not taken
            got, deadline = [], time.monotonic() + 10
            while len(got) < len(sent) and time.monotonic() < deadline:
                got += [m for m in v.pump() if m.get_type() != "SYSTEM_TIME"]
                time.sleep(0.01)
            order = [m.get_type() for m in got]
            assert order == [name for name, _ in sent]
            assert [m.count for m in got if m.get_type() == "MISSION_COUNT"] == [k for n, k in sent
                                                                                 if n == "MISSION_COUNT"]  # fmt: skip
        finally:
            v.close()
