"""``heli-gcs watch``: the dashboard's state from messages (no bus), its screen, then the real thing under tmux
during a lockstep flight, and piped (status lines, as before)."""

import math
import os
import shutil
import subprocess
import sys
import time

import pytest
from fakes import start_hover_flight
from rich.console import Console

from gcs.dashboard import DashboardModel, bar
from gcs.dashboard_view import render
from helisitl.protocol import constants as c
from helisitl.protocol import dialect

GROUND = dialect.new_mav(255, 190)
AUTOPILOT, SIMULATOR = dialect.new_mav(1, c.AUTOPILOT_COMPID), dialect.new_mav(1, c.SIM_COMPID)
STRANGER = dialect.new_mav(7, c.AUTOPILOT_COMPID)


def _decoded(msg, mav):
    return GROUND.decode(bytearray(msg.pack(mav)))


def _ctrl_pos(low, up, z1, d1_hat, mav=AUTOPILOT):
    zero = [0.0] * 3
    vectors = [zero, zero, zero, low, up, z1, zero, zero, zero, zero, d1_hat, zero, zero, zero]
    return _decoded(mav.heli_ctrl_pos_encode(1000, *vectors, 30.0), mav)


def _flight(model):
    armed = c.MAV_MODE_FLAG_SAFETY_ARMED | c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for msg, mav in (
        (SIMULATOR.system_time_encode(12_340_000, 12_340), SIMULATOR),
        (AUTOPILOT.heartbeat_encode(2, 0, armed, c.MODES["trajectory"], 4), AUTOPILOT),
        (AUTOPILOT.local_position_ned_encode(1, 5.0, 1.0, -10.0, 0, 0, 0), AUTOPILOT),
        (AUTOPILOT.attitude_encode(1, 0.01, -0.02, 0.3, 0, 0, 0), AUTOPILOT),
        (SIMULATOR.heli_sim_truth_encode(1, [0.11, 0.19, 0.31], [0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3), SIMULATOR),
        (SIMULATOR.named_value_float_encode(1, b"rtf", 2.01), SIMULATOR),
        (AUTOPILOT.heli_link_stats_encode(1, 500, 1, 0, 0, 0, 2, 0), AUTOPILOT),
    ):
        model.note(_decoded(msg, mav))
    model.note(_ctrl_pos([0.0, -5.0, -20.0], [10.0, 5.0, -2.0], [0.01, 0.02, -0.03], [0.1, 0.2, 0.3]))
    model.text("boundary X refused: lower not below upper")


def test_the_state_is_what_the_messages_said():
    model = DashboardModel()
    _flight(model)
    s = model.state()
    assert (s.time_s, s.rtf, s.mode, s.armed) == (pytest.approx(12.34), pytest.approx(2.01), "trajectory", True)
    x, y, z = s.axes[:3]
    assert (x.value, x.lower, x.upper, x.error) == (5.0, 0.0, 10.0, pytest.approx(0.01))
    assert x.margin == 5.0 and y.margin == 4.0 and z.margin == 8.0
    assert s.axes[5].value == pytest.approx(0.3) and s.axes[5].margin is None  # no HELI_CTRL_ATT yet
    assert s.d1_hat == pytest.approx((0.1, 0.2, 0.3)) and s.d1 == pytest.approx((0.11, 0.19, 0.31))
    assert s.link["frames_ok"] == 500 and s.link["bad_crc"] == 1 and s.link["resends"] == 2
    assert s.texts == ("boundary X refused: lower not below upper",)


def test_another_systems_messages_and_non_finite_fields_change_nothing():
    model = DashboardModel()
    _flight(model)
    before = model.state()
    model.note(_decoded(STRANGER.local_position_ned_encode(1, 99.0, 99.0, 99.0, 0, 0, 0), STRANGER))
    model.note(_ctrl_pos([-99.0] * 3, [99.0] * 3, [9.0] * 3, [9.0] * 3, mav=STRANGER))
    model.note(_decoded(AUTOPILOT.local_position_ned_encode(1, math.nan, 1.0, -10.0, 0, 0, 0), AUTOPILOT))
    model.note(_ctrl_pos([math.inf, 0.0, 0.0], [10.0, 5.0, -2.0], [0.0] * 3, [0.0] * 3))
    # someone else's clock (a SYSTEM_TIME from the autopilot's ids) never moves the time
    model.note(_decoded(AUTOPILOT.system_time_encode(4_000_000_000_000, 0), AUTOPILOT))
    after = model.state()
    assert after.axes == before.axes and after.time_s == before.time_s and after.d1_hat == before.d1_hat


def test_bar_marks_the_state_inside_or_beyond_its_bounds():
    from gcs.dashboard import Axis

    assert bar(Axis("X", 5.0, 0.0, 10.0), 10) == "[-----|----]"
    assert bar(Axis("X", -1.0, 0.0, 10.0), 10) == "[<---------]"
    assert bar(Axis("X", 11.0, 0.0, 10.0), 10) == "[--------->]"
    assert bar(Axis("X", 5.0), 4) == "[....]"
    assert Axis("X", 11.0, 0.0, 10.0).margin == -1.0


def test_the_screen_shows_every_field():
    model = DashboardModel()
    _flight(model)
    console = Console(width=160, record=True, file=open(os.devnull, "w"))  # noqa: SIM115 - closed with it
    console.print(render(model.state()))
    screen = console.export_text()
    for shown in ("t=12.34 s", "rtf x2.01", "mode trajectory", "ARMED", "[" + "-" * 30 + "|", "margin",
                  "track err", "0.0100", "(0.100,0.200,0.300)", "(0.110,0.190,0.310)", "frames_ok 500",
                  "bad_crc 1", "boundary X refused"):  # fmt: skip
        assert shown in screen, shown


# -- slow: a lockstep flight watched under tmux, and piped --------------------------------------------------


def _wait(predicate, what, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)
    return value


@pytest.fixture(scope="module")
def flight(module_sitl):
    """A hovering lockstep run at 2x, armed, in trajectory mode: (sitl, vehicle, bus URL)."""
    s = module_sitl
    with s.bus(sysid=250) as bus:
        try:
            v = start_hover_flight(s, bus, 1.0)
            yield s, v, f"zenoh:{s.run_id}@tcp/127.0.0.1:{s.port}"
        finally:
            s.close()


def _watch_command(url, *args):
    return [sys.executable, "-m", "gcs.cli", "--connect", url, "--timeout", "30", "watch", *args]


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")
def test_the_dashboard_under_tmux_shows_every_field(flight):
    from gcs import Refused

    s, v, url = flight
    session = f"dash-{s.run_id}"
    # the tmux server keeps the environment of whoever started it (COLUMNS=80 under pytest): the pane's size rules
    command = " ".join(["env", "-u", "COLUMNS", "-u", "LINES", *_watch_command(url, "--duration", "600")])
    env = {"PYTHONPATH": os.environ.get("PYTHONPATH", ""), "TERM": "xterm-256color"}
    subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "160", "-y", "50",
                    *[f"-e{k}={val}" for k, val in env.items()], command], check=True)  # fmt: skip
    try:

        def pane():
            return subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True,
                                  text=True).stdout  # fmt: skip

        _wait(lambda: "heli-gcs watch" in pane(), "the dashboard")
        with pytest.raises(Refused):  # an event: its STATUSTEXT appears among the last ones
            v.boundaries.set("X", lower="14", upper="3")

        def complete():
            text = pane()
            wanted = ("mode trajectory", "ARMED", "rtf x", "t=", "margin", "track err", "|", "frames_ok",
                      "refused")  # fmt: skip
            dashes = [row for row in text.splitlines() if row.strip().startswith(("│ d1", "│ d2"))]
            estimates = all(row.count("(") == 3 for row in dashes) and len(dashes) == 2
            return all(w in text for w in wanted) and estimates and text

        try:
            text = _wait(complete, "every field on the pane")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; the pane:\n{pane()}") from None
        rows = {row.split("│")[1].strip(): row for row in text.splitlines() if row.count("│") > 6}
        for axis in ("X", "Y", "Z", "phi", "theta", "psi"):
            assert "|" in rows[axis] or "<" in rows[axis] or ">" in rows[axis], rows.get(axis)
        t0 = float(text.split("t=")[1].split()[0])
        later = _wait(lambda: (p := pane()) and float(p.split("t=")[1].split()[0]) > t0 + 1.0 and p, "time moving")
        assert "heli-gcs watch" in later
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_watch_piped_prints_status_lines(flight):
    _s, _v, url = flight
    piped = subprocess.run(_watch_command(url, "--duration", "2"), capture_output=True, text=True, timeout=240)
    assert piped.returncode == 0, piped.stderr
    rows = piped.stdout.splitlines()
    assert sum(row.startswith("t=") for row in rows) >= 3 and " mode=trajectory armed " in rows[-1]
    assert "\x1b[" not in piped.stdout  # no terminal codes: plain lines
