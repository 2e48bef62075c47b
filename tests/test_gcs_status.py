"""The ground station's status line from the frames it heard, without a bus: a replayed transport feeds the
vehicle handle the autopilot's and the simulator's messages."""

import pytest
from fakes import MAV, Replay

from gcs import Vehicle
from gcs.telemetry import mission_text
from helisitl.protocol import constants as c
from helisitl.protocol import dialect

AUTOPILOT = dialect.new_mav(1, c.AUTOPILOT_COMPID)
SIMULATOR = dialect.new_mav(1, c.SIM_COMPID)


def _frame(msg, sender=AUTOPILOT):
    return MAV.decode(bytearray(msg.pack(sender)))


def _status(mission_current) -> str:
    hold = c.MODES["hold"]
    frames = [
        _frame(MAV.heartbeat_encode(c.MAV_TYPE_HELICOPTER, c.MAV_AUTOPILOT_GENERIC, 0, hold, c.MAV_STATE_ACTIVE)),
        _frame(MAV.local_position_ned_encode(1000, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0)),
        _frame(MAV.system_time_encode(5_000_000, 5000), SIMULATOR),
    ]
    if mission_current is not None:
        frames.append(_frame(mission_current))
    v = Vehicle(Replay([frames]), 1, c.AUTOPILOT_COMPID)
    v.pump()
    return v.telemetry.status_line()


def test_status_shows_no_mission_as_none_not_the_invalid_total():
    """With no mission the autopilot sends MISSION_CURRENT total = UINT16_MAX, which is no item count."""
    line = _status(MAV.mission_current_encode(0, c.MISSION_TOTAL_NONE, c.MISSION_STATE_NO_MISSION))
    assert line.startswith("t=5.00s mode=hold pos=(1.00,2.00,-10.00)")
    assert " mission=none" in line and f"/{c.MISSION_TOTAL_NONE}" not in line


def test_status_shows_the_current_item_of_a_loaded_mission_and_nothing_before_mission_current():
    assert " mission=2/5" in _status(MAV.mission_current_encode(2, 5, c.MISSION_STATE_ACTIVE))
    assert "mission=" not in _status(None)


@pytest.mark.parametrize(
    ("progress", "text"),
    [
        (None, ""),
        ((0, c.MISSION_TOTAL_NONE, c.MISSION_STATE_NO_MISSION), " mission=none"),
        ((0, c.MISSION_TOTAL_NONE, c.MISSION_STATE_NOT_STARTED), " mission=none"),
        ((0, 0, c.MISSION_STATE_NO_MISSION), " mission=none"),
        ((0, 0, c.MISSION_STATE_NOT_STARTED), ""),  # total 0: the vehicle does not report one
        ((3, 7, c.MISSION_STATE_ACTIVE), " mission=3/7"),
    ],
)
def test_mission_text(progress, text):
    assert mission_text(progress) == text
