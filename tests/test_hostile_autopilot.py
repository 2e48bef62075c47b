"""Hostile input: crashes and authority in the autopilot and simulator process shells.

Each test names the finding it covers. Most drive the process classes sans-IO (a stand-in bus that
records what they publish); two use real buses: the simulator's actuator authority (in this process)
and the autopilot process fed hostile frames.
"""

import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from fakes import MAV, FakeBus, Replay, acks, command, hover_fields, received, texts

from autopilot import process as ap_mod
from autopilot.services import mission as mission_mod
from autopilot.services.events import reply, statustext_chunks
from autopilot.services.failsafes import Failsafes
from autopilot.services.telemetry import Telemetry
from gcs import cli as gcs_cli
from gcs.vehicle import TextAssembler, Vehicle
from helisitl.protocol import codec, dialect
from helisitl.protocol import constants as c
from helisitl.protocol.frames import FrameEncoder, LinkCounters
from helisitl.transport import bus as busmod
from simulator import process as sim_mod

SIM = (1, c.SIM_COMPID)
NON_FINITE = (math.nan, math.inf, -math.inf)


# -- finding 1: COMMAND_LONG 176/224/300/512 and ARM with NaN or inf --------------------------------
VALID = {  # a valid use of each command, whose parameters the test then spoils one at a time
    c.CMD_DO_SET_MODE: (c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, c.HOLD),
    c.CMD_DO_SET_MISSION_CURRENT: (0,),
    c.CMD_MISSION_START: (0, 0),
    c.CMD_REQUEST_MESSAGE: (c.MSG_AUTOPILOT_VERSION,),
    c.CMD_ARM_DISARM: (0,),
}


def test_a_non_finite_command_parameter_is_denied_and_changes_nothing(pilot):
    """Guards against (finding 1): NaN/inf in param1 reached int() (exit 1); ARM with NaN was ACCEPTED and disarmed.
    A parameter the command reads is checked (NaN only where it stands for the default); the others are
    "not used" and ignored, NaN too (what MAVSDK sends)."""
    from autopilot.services.commands import COMMANDS

    bus = pilot.bus
    pilot.armed, pilot.mode, pilot.mission_seq = True, c.HOLD, 0
    for cmd, valid in VALID.items():
        spec = COMMANDS[cmd]
        pilot.on_input(command(cmd, *valid))
        answer = acks(bus)  # of the valid command (a disarm in flight, a mission with none: refused even so)
        bus.take()
        for index in range(7):
            for bad in NON_FINITE:
                params = list(valid) + [0.0] * (7 - len(valid))
                params[index] = bad
                pilot.on_input(command(cmd, *params))
                read = index + 1 in spec.reads and not (math.isnan(bad) and index + 1 in spec.nan_default)
                if read:
                    assert acks(bus) == [(cmd, c.MAV_RESULT_DENIED)], (cmd, index, bad)
                    assert not bus.take("AUTOPILOT_VERSION")
                else:  # not read: the same answer as without it
                    assert acks(bus) == answer, (cmd, index, bad)
                    bus.take()
                assert (pilot.armed, pilot.mode, pilot.mission_seq) == (True, c.HOLD, 0), (cmd, index, bad)
                assert pilot.input_errors == 0
    for off_spec in (0.7, 2.0, -1.0):  # ARM's param1 is 0 or 1 (common.xml): anything else is invalid
        pilot.on_input(command(c.CMD_ARM_DISARM, off_spec))
        assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_DENIED)] and pilot.armed
    pilot.on_input(command(c.CMD_DO_SET_MODE, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1.5))  # no mode 1.5
    assert acks(bus) == [(c.CMD_DO_SET_MODE, c.MAV_RESULT_DENIED)] and pilot.mode == c.HOLD
    pilot.mode = c.STANDBY  # on the ground (mode standby is refused in flight)
    pilot.on_input(command(c.CMD_ARM_DISARM, 0.0))  # there the valid command still works
    assert acks(bus)[-1] == (c.CMD_ARM_DISARM, c.MAV_RESULT_ACCEPTED) and not pilot.armed


# -- finding 2: a non-finite state and telemetry ----------------------------------------------------
@pytest.mark.parametrize("field", [7, 3, 8], ids=["velocity", "attitude", "velocity-y"])
@pytest.mark.parametrize("bad", NON_FINITE, ids=["nan", "inf", "-inf"])
def test_a_non_finite_state_does_not_stop_telemetry_and_is_reported_once(pilot, hover, field, bad):
    """Guards against (finding 2): ODOMETRY with a NaN velocity or attitude reached round(nan) in telemetry (exit 1)."""
    bus, dt = pilot.bus, hover.control_dt_us
    good = hover_fields(hover)
    spoiled = good.copy()
    spoiled[field] = bad
    pilot.on_state_values(0, good)
    bus.take()
    for k in range(1, 300):  # 1.2 s of frames: every telemetry kind comes due at least once
        pilot.on_state_values(k * dt, spoiled)
    kinds = {m.get_type() for m in bus.sent}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_ACTUATOR_CONTROLS"} <= kinds
    assert not {"GLOBAL_POSITION_INT", "VFR_HUD"} & kinds  # their integer fields cannot say NaN: withheld
    said = texts(bus)
    assert sum(t.startswith("state not finite") for t in said) == 1, said
    pilot.on_state_values(300 * dt, good)
    pilot.on_state_values(400 * dt, good)
    assert "GLOBAL_POSITION_INT" in {m.get_type() for m in bus.sent}
    assert any(t.startswith("state finite again") for t in texts(bus))


def test_telemetry_of_a_finite_state_beyond_every_range_does_not_raise():
    """Guards against (finding 2): a finite yaw of 1e308 made degrees() inf and inf % 360 NaN before round()."""
    m = np.array([1e308, -1e308, 1e308, 1e307, -1e307, 1e307, 0.0, 0.0, 1e308, 0.0, 0.0, 0.0])
    link = LinkCounters()
    out = Telemetry().tick(0, m, np.zeros(16), mode=c.HOLD, armed=True, state_lost=False, active=True,
                           mission_current=lambda: reply("MISSION_CURRENT", 0, 0, 0, 0), link=link)  # fmt: skip
    g = next(r.fields for r in out if r.name == "GLOBAL_POSITION_INT")
    assert abs(g["vx"]) <= 32767 and 0 <= g["hdg"] < 36000


# -- finding 3: the clock comes from the simulator only ---------------------------------------------
def test_a_system_time_from_a_ground_station_moves_nothing(pilot, hover):
    """Guards against (finding 3): one SYSTEM_TIME from sysid 255 moved sim_now_us: a false failsafe, a boundary for
    t = 15 s applied at once, later updates refused as in the past."""
    bus = pilot.bus
    fields = hover_fields(hover)
    pilot.on_state_values(0, fields)
    bus.take()
    unix_us = int(time.time() * 1e6)
    for src in ((c.GCS_SYSID, c.GCS_COMPID), (1, c.AUTOPILOT_COMPID), (1, 2)):
        pilot.on_clock(received(MAV.system_time_encode(unix_us, 0), src))
    assert pilot.sim_now_us == 0 and not pilot.state_lost
    said = texts(bus)
    assert not any("FAILSAFE" in t for t in said) and sum("ignoring SYSTEM_TIME" in t for t in said) == 3, said
    assert pilot.refusals.counts["SYSTEM_TIME"] == 3
    zeros = [0.0] * 3
    pilot.on_input(received(MAV.heli_boundary_encode(1, 1, 1, c.AXIS_X, 15_000_000, -50.0, 0, zeros, zeros, zeros,
                                                     50.0, 0, zeros, zeros, zeros)))  # fmt: skip
    assert [m.result for m in bus.take("HELI_BOUNDARY_ACK")] == [c.HELI_RESULT_ACCEPTED]  # not "in the past"
    pilot.on_state_values(10_000, fields)
    assert pilot.refs.pending and pilot.refs.pending[0][0] == 15_000_000  # still waiting for t = 15 s
    pilot.on_clock(received(MAV.system_time_encode(200_000, 200), SIM))  # the simulator's own clock counts
    assert pilot.sim_now_us == 200_000 and pilot.state_lost
    assert f"1/{c.SIM_COMPID}/mav/ODOMETRY" in bus.patterns  # the state and the clock: the simulator's keys only
    assert f"1/{c.SIM_COMPID}/mav/SYSTEM_TIME" in bus.patterns


# -- finding 4: the GCS-loss timer counts the watched ground station only ----------------------------
def test_only_the_watched_ground_stations_heartbeat_refreshes_the_gcs_loss_timer(hover):
    """Guards against (finding 4): any type-6 HEARTBEAT refreshed the GCS-loss timer."""
    gcs_beat = MAV.heartbeat_encode(c.MAV_TYPE_GCS, c.MAV_AUTOPILOT_INVALID, 0, 0, c.MAV_STATE_ACTIVE)
    pilot = ap_mod.Autopilot(hover, FakeBus())
    for src in ((254, c.GCS_COMPID), (1, c.GCS_COMPID), (1, c.AUTOPILOT_COMPID), (7, 1)):  # own system too
        pilot.on_input(received(gcs_beat, src))
        assert pilot.failsafes.gcs_seen_us is None, src
    assert pilot.refusals.counts["HEARTBEAT"] == 4
    pilot.on_input(received(MAV.heartbeat_encode(c.MAV_TYPE_HELICOPTER, 0, 0, 0, 0), (c.GCS_SYSID, 1)))
    assert pilot.failsafes.gcs_seen_us is None  # the watched system, but not as a ground station
    pilot.on_input(received(gcs_beat, (c.GCS_SYSID, c.GCS_COMPID)))
    assert pilot.failsafes.gcs_seen_us == 0
    mine = ap_mod.Autopilot(hover, FakeBus(), gcs_sysid=200)  # ArduPilot's SYSID_MYGCS = 200
    mine.on_input(received(gcs_beat, (c.GCS_SYSID, c.GCS_COMPID)))
    assert mine.failsafes.gcs_seen_us is None
    mine.on_input(received(gcs_beat, (200, c.GCS_COMPID)))
    assert mine.failsafes.gcs_seen_us == 0
    with pytest.raises(ValueError):
        Failsafes(100_000, 1_000_000, gcs_sysid=1, own_sysid=1)  # never the vehicle's own id
    assert ap_mod.main(["--gcs-sysid", "1", "--run-id", "x"]) == 2


# -- finding 6: one mission transfer at a time --------------------------------------------------------
def _item(seq, x, src):
    return received(MAV.mission_item_int_encode(1, 1, seq, c.FRAME_LOCAL_NED, c.NAV_WAYPOINT, 0, 1, 0, 0.5, 0, 0,
                                                int(x * 1e4), 0, -5.0), src)  # fmt: skip


def _count(n, src):
    return received(MAV.mission_count_encode(1, 1, n, c.MISSION_TYPE_MISSION), src)


def test_a_second_party_cannot_take_over_a_mission_upload_in_progress():
    """Guards against (finding 6): a MISSION_COUNT from a second ground station restarted the upload in progress
    (uploads of 3 and 2 items merged, ACCEPTED to both)."""
    a, b = (c.GCS_SYSID, c.GCS_COMPID), (254, c.GCS_COMPID)
    server = mission_mod.MissionServer((47.0, 8.0, 500.0))
    acks_to = {a: [], b: []}
    installed = []

    def feed(msg, now=0.0):
        replies, events = server.handle(msg, now)
        for r in replies:
            if r.name == "MISSION_ACK":
                acks_to[(r.fields["target_system"], r.fields["target_component"])].append(r.fields["type"])
        installed.extend(e.items for e in events if isinstance(e, mission_mod.Installed))

    feed(_count(3, a))
    feed(_item(0, 10.0, a))
    feed(_count(2, b))  # B starts while A is at item 1
    feed(_item(1, 11.0, a))
    feed(_item(0, 90.0, b))
    feed(received(MAV.mission_clear_all_encode(1, 1, c.MISSION_TYPE_MISSION), b))  # nor may B clear it
    feed(_item(1, 91.0, b))
    feed(_item(2, 12.0, a))
    assert acks_to[b] == [mission_mod.DENIED] * 4  # its COUNT, its two items and its CLEAR_ALL
    assert acks_to[a] == [mission_mod.ACCEPTED]
    assert len(installed) == 1 and [i.x for i in installed[0]] == [100_000, 110_000, 120_000]  # A's own 3 items


def test_a_mission_upload_that_timed_out_frees_the_lock():
    a, b = (c.GCS_SYSID, c.GCS_COMPID), (254, c.GCS_COMPID)
    server = mission_mod.MissionServer((47.0, 8.0, 500.0))
    server.handle(_count(3, a), 0.0)
    assert server.handle(_count(2, b), 1.0)[0][0].fields["type"] == mission_mod.DENIED
    now, cancelled = 0.0, []
    while server.upload is not None and now < 10.0:
        now += mission_mod.ITEM_TIMEOUT_S
        cancelled += [r.fields["type"] for r in server.tick(now)[0] if r.name == "MISSION_ACK"]
    assert cancelled == [mission_mod.OPERATION_CANCELLED]  # A is told its upload was given up
    replies, _ = server.handle(_count(2, b), now)
    assert [(r.name, r.fields["target_system"], r.fields["seq"]) for r in replies] == [("MISSION_REQUEST_INT", 254, 0)]


# -- finding 7: COMMAND_INT, SET_MODE's ack, long STATUSTEXT, watch after 500 texts ------------------
def test_command_int_is_handled_like_command_long(pilot):
    """Guards against (finding 7): COMMAND_INT was advertised in the capabilities but not handled (no answer)."""
    assert c.CAPABILITIES & c.TAKEN["MAV_PROTOCOL_CAPABILITY_COMMAND_INT"]
    bus = pilot.bus
    pilot.on_input(received(MAV.command_int_encode(1, 1, 0, c.CMD_ARM_DISARM, 0, 0, 1.0, 0, 0, 0, 0, 0, 0)))
    assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_ACCEPTED)] and pilot.armed
    pilot.on_input(received(MAV.command_int_encode(1, 1, 0, c.CMD_DO_SET_MODE, 0, 0,
                                                   float(c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), c.HOLD, 0, 0, 0, 0,
                                                   0)))  # fmt: skip
    assert acks(bus) == [(c.CMD_DO_SET_MODE, c.MAV_RESULT_ACCEPTED)] and pilot.mode == c.HOLD
    pilot.on_input(received(MAV.command_int_encode(1, 1, 0, c.CMD_REQUEST_MESSAGE, 0, 0, c.MSG_AUTOPILOT_VERSION, 0,
                                                   0, 0, 0, 0, math.inf)))  # fmt: skip
    assert acks(bus) == [(c.CMD_REQUEST_MESSAGE, c.MAV_RESULT_DENIED)]  # z is param7: checked the same
    pilot.on_input(received(MAV.command_int_encode(1, 1, 0, c.CMD_REQUEST_MESSAGE, 0, 0, c.MSG_AUTOPILOT_VERSION, 0,
                                                   0, 0, 0, 0, math.nan)))  # fmt: skip
    assert acks(bus) == [(c.CMD_REQUEST_MESSAGE, c.MAV_RESULT_ACCEPTED)]  # NaN: the default response target


def test_set_mode_is_answered_with_a_command_ack(pilot):
    """Guards against (finding 7): SET_MODE got no answer (ArduPilot acks it with COMMAND_ACK, command = its id)."""
    bus = pilot.bus
    pilot.on_input(received(MAV.set_mode_encode(1, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, c.HOLD)))
    assert acks(bus) == [(c.MSG_SET_MODE, c.MAV_RESULT_ACCEPTED)] and pilot.mode == c.HOLD
    pilot.on_input(received(MAV.set_mode_encode(1, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, c.MISSION)))  # no mission
    assert acks(bus) == [(c.MSG_SET_MODE, c.MAV_RESULT_DENIED)] and pilot.mode == c.HOLD
    pilot.on_input(received(MAV.set_mode_encode(1, 0, c.STANDBY)))  # not a custom mode: not ours
    assert acks(bus) == [(c.MSG_SET_MODE, c.MAV_RESULT_UNSUPPORTED)] and pilot.mode == c.HOLD


@pytest.mark.parametrize("length", [51, 100, 149, 399])
def test_a_long_statustext_goes_out_in_chunks_and_the_ground_station_joins_them(pilot, length):
    """Guards against (finding 7): a STATUSTEXT over 50 bytes was cut instead of chunked (MAVLink 2 id, chunk_seq)."""
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    pilot.status(text)
    frames = pilot.bus.take("STATUSTEXT")
    assert len(frames) == length // c.STATUSTEXT_LEN + 1 and len({f.id for f in frames}) == 1 and frames[0].id
    assert [f.chunk_seq for f in frames] == list(range(len(frames)))
    assembler = TextAssembler()
    joined = [t for f in frames if (t := assembler.add(f)) is not None]
    assert joined == [text]
    pilot.status("short")
    assert [(f.text, f.id) for f in pilot.bus.take("STATUSTEXT")] == [("short", 0)]
    assert len(statustext_chunks("x" * 10_000, 9)) == 8  # a runaway text is bounded


def test_heli_gcs_watch_keeps_showing_statustext_after_500(monkeypatch, capsys):
    """Guards against (finding 7): `heli-gcs watch` stopped showing STATUSTEXT after 500 (its deque was full)."""
    autopilot_mav, simulator_mav = dialect.new_mav(1, c.AUTOPILOT_COMPID), dialect.new_mav(1, c.SIM_COMPID)

    def frame(msg, mav=autopilot_mav):
        return MAV.decode(bytearray(msg.pack(mav)))

    batches = []
    for k in range(80):  # 10 texts per 0.1 simulated s: 800 texts in 8 s, on the simulator's clock
        batch = [frame(MAV.statustext_encode(c.SEVERITY_INFO, f"text {10 * k + i}".encode())) for i in range(10)]
        batches.append([*batch, frame(MAV.system_time_encode(k * 100_000, k * 100), simulator_mav)])
    v = Vehicle(Replay(batches))
    monkeypatch.setattr(gcs_cli, "_status", lambda v, a: "status")
    monkeypatch.setattr(gcs_cli.time, "sleep", lambda s: None)
    gcs_cli.cmd_watch(SimpleNamespace(period=100.0, duration=7.85), v)
    out = capsys.readouterr().out
    assert "] text 499\n" in out and "] text 500\n" in out and "] text 799\n" in out


# -- finding 5: heli-sim flies its own autopilot's commands only (real buses, in this process) --------
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_simulator_applies_actuator_commands_from_its_own_autopilot_only(sitl, hover):
    """Guards against (finding 5): heli-sim applied HIL_ACTUATOR_CONTROLS from any sender, past arming and the SPA."""
    own, hostile = np.zeros(16), np.zeros(16)
    own[0], hostile[0:4] = 0.3, (1.0, 0.9, -0.9, 0.9)
    applied = []
    with sitl.bus() as hub, \
            busmod.Bus(sitl.run_id, 1, c.AUTOPILOT_COMPID, "autopilot", busmod.BusConfig.member(sitl.port)) as ap, \
            busmod.Bus(sitl.run_id, 1, c.SIM_COMPID, "sim", busmod.BusConfig.member(sitl.port)) as simbus:  # fmt: skip
        sim = sim_mod.Simulator(hover, 1, simbus)
        real_apply = sim._apply
        sim._apply = lambda values: (applied.append(values[codec.COMMAND_CONTROLS][0]), real_apply(values))
        states = ap.subscribe_values("ODOMETRY", source=f"1/{c.SIM_COMPID}", lockstep=True)
        pack = FrameEncoder(1, c.AUTOPILOT_COMPID).packer("HIL_ACTUATOR_CONTROLS").pack
        # the hostile party claims the autopilot's system id and a component of its own, over the hub
        pack_hostile = FrameEncoder(1, 2).packer("HIL_ACTUATOR_CONTROLS").pack
        put_own = ap.lockstep_publisher("HIL_ACTUATOR_CONTROLS")  # the line the simulator waits on
        frames = 50
        assert hub.wait_for_subscriber("HIL_ACTUATOR_CONTROLS", timeout=10)  # the simulator's count of others'
        # the line linked first, as Simulator.wait_for_autopilot does (on a loaded machine it took > 5 s, the
        # simulator's silence bound; a state or an answer lost before that would be re-sent after 20 ms)
        assert simbus.wait_for_lockstep_peer("ODOMETRY", 60)
        done = {}
        runner = threading.Thread(target=lambda: done.update(sim.run(frames * hover.control_dt_us * 1e-6)))
        runner.start()
        while runner.is_alive():
            values = states.wait(0.2)
            if values is None:
                continue
            t_us = values[codec.ODOMETRY_STAMP]
            bad = pack_hostile(codec.actuator_controls_values(t_us, hostile, True))
            hub.publish_frame("HIL_ACTUATOR_CONTROLS", bad, sysid=1, compid=2)
            time.sleep(0.002)  # the hostile answer is there first
            put_own(pack(codec.actuator_controls_values(t_us, own, True)))
        runner.join(30)
    assert done["frames"] == frames and len(applied) == frames
    assert applied == [pytest.approx(0.3)] * frames  # every frame flew the autopilot's command
    # and the hostile ones were counted (the last may come after the run's last look)
    assert frames - 1 <= done["foreign_commands"] <= frames + done["resends"]


# -- findings 1-3 on the real process -----------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_autopilot_process_survives_non_finite_commands_states_and_a_foreign_clock(sitl, hover):
    """Guards against (findings 1-3): one frame (a NaN command, a NaN state) made heli-autopilot exit with status 1."""
    with sitl.bus() as bus:
        acks_sub = bus.subscribe(f"1/{c.AUTOPILOT_COMPID}/mav/COMMAND_ACK")
        status = bus.subscribe(f"1/{c.AUTOPILOT_COMPID}/mav/STATUSTEXT")
        beats = bus.subscribe(f"1/{c.AUTOPILOT_COMPID}/mav/HEARTBEAT")
        proc = sitl.start("autopilot.process", "--scenario", "hover")
        assert beats.recv(timeout=90) is not None
        sent = []
        for cmd, valid in VALID.items():
            params = list(valid) + [0.0] * (7 - len(valid))
            params[0] = math.nan
            bus.publish(MAV.command_long_encode(1, 1, cmd, 0, *params))
            sent.append(cmd)
        sim = FrameEncoder(*SIM).packer("ODOMETRY").pack
        fields = hover_fields(hover)
        for k in range(30):
            if k == 5:
                bus.publish(MAV.system_time_encode(int(time.time() * 1e6), 0))  # a ground station's Unix time
            fields[7] = math.nan if k >= 10 else 0.0
            frame = sim(codec.odometry_values(k * hover.control_dt_us, fields))
            bus.session.put(busmod.lockstep_key(sitl.run_id, *SIM, "ODOMETRY"), frame)  # the simulator's line
            time.sleep(0.005)
        bus.publish(MAV.command_long_encode(1, 1, c.CMD_REQUEST_MESSAGE, 0, c.MSG_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        got = []
        while len(got) <= len(sent) and (m := acks_sub.recv(timeout=10)) is not None:
            got.append((m.command, m.result))
        alive = proc.poll() is None
        time.sleep(0.5)
        assembler = TextAssembler()
        said = [t for m in status.drain() if (t := assembler.add(m)) is not None]
    assert got[-1] == (c.CMD_REQUEST_MESSAGE, c.MAV_RESULT_ACCEPTED) and alive, "heli-autopilot still answers"
    assert sorted(got[:-1]) == sorted((cmd, c.MAV_RESULT_DENIED) for cmd in sent)
    assert any(t.startswith("state not finite") for t in said), said
    assert not any("FAILSAFE" in t for t in said), said


# -- a flood of service messages never holds up the lockstep (the 100k bus burst of test_hostile_flight) ----
class _Queued:
    def __init__(self, messages):
        self.messages = list(messages)

    def try_recv(self):
        return self.messages.pop(0) if self.messages else None

    def drain(self, limit):
        out, self.messages = self.messages[:limit], self.messages[limit:]
        return out


def test_a_look_at_the_services_stops_at_its_budget_and_the_next_one_goes_on_where_it_stopped(pilot, monkeypatch):
    # main handled up to 19 x 64 messages per look: under a hostile burst on a loaded machine that took over
    # 5 s, with no answer to the simulator meanwhile (it stopped: "no actuator command ... after 5.12 s")
    handled = []
    monkeypatch.setattr(pilot, "on_input", handled.append)
    monkeypatch.setattr(ap_mod, "INPUT_BUDGET_S", 0.0)  # spent after each message
    pilot.inputs = _Queued(["a0", "b0", "a1"])
    looks = []
    for _ in range(4):
        pilot.poll_inputs()
        looks.append(list(handled))
        handled.clear()
    assert looks == [["a0"], ["b0"], ["a1"], []]
    # within its budget, a look takes everything, in the order it arrived
    monkeypatch.setattr(ap_mod, "INPUT_BUDGET_S", 60.0)
    pilot.inputs = _Queued(["a0", "b0", "a1", "c0"])
    pilot.poll_inputs()
    assert handled == ["a0", "b0", "a1", "c0"]
