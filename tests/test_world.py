"""A fleet in one world: the [[fleet.vehicle]] tables, the seed rule, and each vehicle of a 3-vehicle world equal
bit for bit to its solo run (no cross-talk through the shared clock, bus or recorder)."""

import contextlib
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from helisitl.core import fleet
from helisitl.core.scenario import SHIPPED, ScenarioError, parse_file
from helisitl.run import cli

PAPER = (SHIPPED / "paper.toml").read_text()


def scenario_with(tmp_path: Path, tables: str, name: str = "fleet.toml") -> Path:
    path = tmp_path / name
    path.write_text(PAPER + "\n" + tables)
    return path


@pytest.mark.parametrize(
    ("tables", "key", "problem"),
    [
        ("[[fleet.vehicle]]\nsysid = 2\nspeed = 3\n", "fleet.vehicle[0].speed", "unknown key"),
        ("[[fleet.vehicle]]\noffset = [0, 5, 0]\n", "fleet.vehicle[0].sysid", "must be an integer system id"),
        ("[[fleet.vehicle]]\nsysid = 0\n", "fleet.vehicle[0].sysid", "in [1, 250]"),
        ("[[fleet.vehicle]]\nsysid = true\n", "fleet.vehicle[0].sysid", "must be an integer"),
        ("[[fleet.vehicle]]\nsysid = 2\n[[fleet.vehicle]]\nsysid = 2\n", "fleet.vehicle[1].sysid", "given twice"),
        ("[[fleet.vehicle]]\nsysid = 1\noffset = [0, 5]\n", "fleet.vehicle[0].offset", "list of 3 numbers"),
        ("[[fleet.vehicle]]\nsysid = 1\noffset = [0, 5000, 0]\n", "fleet.vehicle[0].offset", "must lie in"),
        ("[[fleet.vehicle]]\nsysid = 1\nseed = -1\n", "fleet.vehicle[0].seed", "must be an integer"),
        ("[fleet]\nvehicle = 3\n", "fleet.vehicle", "array of tables"),
        ("[fleet]\nspacing = [0, 1e9, 0]\n", "fleet.spacing", "must lie in"),
        ("[fleet]\nlead = 1\n", "fleet.lead", "unknown key"),
    ],
)
def test_a_bad_fleet_table_names_its_key(tmp_path, tables, key, problem):
    with pytest.raises(ScenarioError) as err:
        parse_file(str(scenario_with(tmp_path, tables)))
    assert key in str(err.value) and problem in str(err.value), str(err.value)


def test_vehicle_tables_are_the_plant_not_a_fleet(tmp_path):
    path = tmp_path / "v.toml"  # [[vehicle]]: the plant's [vehicle] made an array, refused as such
    path.write_text(PAPER.replace("[vehicle]", "[[vehicle]]", 1))
    with pytest.raises(ScenarioError, match=r"\[vehicle\]: must be a table"):
        parse_file(str(path))


def test_a_bad_fleet_table_starts_nothing(tmp_path, capsys):
    path = scenario_with(tmp_path, "[[fleet.vehicle]]\nsysid = 300\n")
    log = tmp_path / "never.mcap"
    assert cli.main(["run", "--scenario", str(path), "--duration", "1", "--log", str(log)]) == 2
    assert "fleet.vehicle[0].sysid" in capsys.readouterr().err
    assert not log.exists()


def test_vehicles_contradicting_the_tables_is_refused_before_any_process(tmp_path, capsys):
    path = scenario_with(tmp_path, "[[fleet.vehicle]]\nsysid = 1\n[[fleet.vehicle]]\nsysid = 4\n")
    assert cli.main(["run", "--scenario", str(path), "--vehicles", "3", "--duration", "1",
                     "--log", str(tmp_path / "x.mcap")]) == 2  # fmt: skip
    assert "has 2 [[fleet.vehicle]] tables" in capsys.readouterr().err
    assert cli.main(["run", "--vehicles", "2", "--in-process", "--duration", "1"]) == 2
    assert "separate processes" in capsys.readouterr().err


def test_the_default_pattern_and_the_seed_rule():
    sc = parse_file("paper")
    specs = fleet.fleet_of(sc, 3)
    assert [s.sysid for s in specs] == [1, 2, 3]
    assert [s.offset for s in specs] == [(0.0, 0.0, 0.0), (0.0, 5.0, 0.0), (0.0, 10.0, 0.0)]
    assert [fleet.vehicle_seed(7, s) for s in specs] == [7, 8, 9]  # a solo run of vehicle K: seed 7 + K - 1
    assert fleet.vehicle_seed(7, fleet.VehicleSpec(3, seed=42)) == 42  # a table's own seed wins
    assert fleet.is_plain(fleet.fleet_of(sc)) and not fleet.is_plain([fleet.VehicleSpec(2)])
    third = fleet.for_vehicle(sc, specs[2])
    assert fleet.for_vehicle(sc, specs[0]) is sc  # vehicle 1 flies the scenario as written
    assert np.array_equal(third.x0[:3], sc.x0[:3] + [0, 10, 0]) and np.array_equal(third.x0[3:], sc.x0[3:])
    for t in (0.0, 3.3, 100.0):  # its trajectory and position bounds moved with it, the angles' not
        assert third.trajectory["Y"](t) == pytest.approx(sc.trajectory["Y"](t) + 10, abs=1e-12)
        assert third.lower["Y"](t) == pytest.approx(sc.lower["Y"](t) + 10, abs=1e-12)
        assert third.upper["X"](t) == sc.upper["X"](t) and third.lower["phi"](t) == sc.lower["phi"](t)
    with pytest.raises(ValueError, match="--vehicles"):
        fleet.fleet_of(sc, 0)


def test_tables_give_sysids_offsets_and_seeds(tmp_path):
    path = scenario_with(
        tmp_path,
        "[fleet]\nspacing = [2, 0, 0]\n[[fleet.vehicle]]\nsysid = 5\n"
        "[[fleet.vehicle]]\nsysid = 9\nseed = 3\n[[fleet.vehicle]]\nsysid = 7\noffset = [0, 0, -4]\n",
    )
    specs = fleet.fleet_of(parse_file(str(path)))
    assert specs == [fleet.VehicleSpec(5, (0.0, 0.0, 0.0)), fleet.VehicleSpec(9, (2.0, 0.0, 0.0), 3),
                     fleet.VehicleSpec(7, (0.0, 0.0, -4.0))]  # fmt: skip


def heli_sitl(tmp_path: Path, name: str, *args: str) -> dict:
    out = tmp_path / f"{name}.json"
    run = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--duration", "12", "--log",
                          str(tmp_path / f"{name}.mcap"), "--metrics-json", str(out), *args],
                         capture_output=True, text=True, timeout=400)  # fmt: skip
    assert run.returncode == 0, (run.stdout[-2000:], run.stderr[-3000:])
    return json.loads(out.read_text())


@pytest.mark.slow
def test_each_vehicle_of_a_world_flies_as_its_solo_run(tmp_path):
    world = heli_sitl(tmp_path, "world", "--vehicles", "3")
    assert world["fleet"]["vehicles"] == 3 and world["fleet"]["frames"] == 12 * 250
    assert world["fleet"]["vehicle_s_per_wall_s"] > 0
    solo = {1: heli_sitl(tmp_path, "solo-1")}  # vehicle 1: the plain single-vehicle run, its JSON the metrics alone
    assert "fleet" not in solo[1]
    for k in (2, 3):  # the same vehicle alone: its system id, offset and seed from one table
        path = scenario_with(tmp_path, f"[[fleet.vehicle]]\nsysid = {k}\noffset = [0, {5 * (k - 1)}, 0]\n"
                             f"seed = {k}\n", f"solo-{k}.toml")  # (paper's seed 1 + k - 1)  # fmt: skip
        solo[k] = heli_sitl(tmp_path, f"solo-{k}", "--scenario", str(path))[str(k)]
    for k in (1, 2, 3):  # (as JSON text: a NaN equals itself there)
        assert json.dumps(world[str(k)]) == json.dumps(solo[k]), f"vehicle {k} differs from its solo run"
    assert json.dumps(world["1"]) != json.dumps(world["2"])  # (their own noise and place: equal only to themselves)


def fly_world(sitl, scenarios: dict, frames: int, answers=lambda k, n: True):
    """A world of ``scenarios`` ({sysid: parsed scenario}) on real buses in this process, its autopilots played
    by the test (a hover thrust each frame, while ``answers(sysid, frames answered)``): (the simulators, the
    world, the exception that ended its run or None)."""
    from helisitl.protocol import codec
    from helisitl.protocol import constants as c
    from helisitl.protocol.frames import FrameEncoder
    from helisitl.transport import bus as busmod
    from simulator.process import Simulator
    from simulator.world import World

    member = busmod.BusConfig.member(sitl.port)
    with contextlib.ExitStack() as stack:
        stack.enter_context(sitl.bus())
        sims, pilots = [], []
        for k, sc in scenarios.items():
            pilot = stack.enter_context(busmod.Bus(sitl.run_id, k, c.AUTOPILOT_COMPID, "autopilot", member))
            simbus = stack.enter_context(busmod.Bus(sitl.run_id, k, c.SIM_COMPID, "sim", member))
            sims.append(Simulator(sc, k, simbus, resend_s=0.05, max_silent=4))
            states = pilot.subscribe_values("ODOMETRY", source=f"{k}/{c.SIM_COMPID}", lockstep=True)
            pack = FrameEncoder(k, c.AUTOPILOT_COMPID).packer("HIL_ACTUATOR_CONTROLS").pack
            pilots.append((k, states, pack, pilot.lockstep_publisher("HIL_ACTUATOR_CONTROLS")))
        for sim in sims:
            assert sim.bus.wait_for_lockstep_peer("ODOMETRY", 60)
        world, ended = World(sims), []

        def run():
            try:
                world.run(frames * sims[0].sc.control_dt_us * 1e-6)
            except Exception as exc:  # noqa: BLE001 - the test looks at what ended the run
                ended.append(exc)

        runner = threading.Thread(target=run)
        runner.start()
        hover_thrust = np.zeros(16)
        hover_thrust[0] = 0.22
        answered = dict.fromkeys(scenarios, 0)
        while runner.is_alive():
            for k, states, pack, put in pilots:
                values = states.wait(0.01)
                if values is None or not answers(k, answered[k]):
                    continue
                answered[k] += 1
                put(pack(codec.actuator_controls_values(values[codec.ODOMETRY_STAMP], hover_thrust, True)))
        runner.join(30)
    return sims, world, (ended[0] if ended else None)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_silent_autopilot_stops_the_whole_world_and_is_named(sitl, hover):
    """The second autopilot stops answering after frame 20: no vehicle advances past it, and the world's error
    names that vehicle's line."""
    from simulator.process import SilentAutopilot

    quiet_after = 20
    sims, _, ended = fly_world(sitl, {1: hover, 2: hover}, 200, lambda k, n: k == 1 or n < quiet_after)
    assert isinstance(ended, SilentAutopilot) and "autopilot 2/1" in str(ended), ended
    assert [s.counters["frames"] for s in sims] == [quiet_after, quiet_after]  # simulated time stood for both
    assert sims[0].counters["resends"] == 0 and sims[1].counters["resends"] >= 4


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_lost_vehicle_ends_the_world_and_only_its_metrics_say_lost(sitl, hover):
    """Vehicle 2 starts 999 m out at 25 m/s outwards: it leaves the simulated world (1 km) within 10 frames. The
    world stops there; the loss names vehicle 2, and the log's lost line counts for vehicle 2 only (a world's
    simulator logs every vehicle's lines under one name: the line names the system)."""
    import dataclasses
    from types import SimpleNamespace

    from helisitl.logs.logseries import vehicle_lost
    from simulator.vehicle import VehicleLost

    x0 = hover.x0.copy()
    x0[0], x0[3] = 999.0, 25.0
    sims, world, ended = fly_world(sitl, {1: hover, 2: dataclasses.replace(hover, x0=x0)}, 200)
    assert isinstance(ended, VehicleLost) and ended.sysid == 2 and world.lost is sims[1], ended
    assert 0 < sims[0].counters["frames"] == sims[1].counters["frames"] + 1 < 15  # vehicle 1 flew that frame
    log = SimpleNamespace(json={"/log/sim": [(0, {"message": str(ended)})]})
    assert "system 2" in str(ended) and vehicle_lost(log, 2) and not vehicle_lost(log, 1) and vehicle_lost(log)
    older = SimpleNamespace(json={"/log/sim": [(0, {"message": "vehicle lost at t = 1.000 s (state [0 0 0])"})]})
    assert vehicle_lost(older, 1) and vehicle_lost(older, 2)  # a line naming no system: any vehicle's


def test_a_world_plan_has_one_simulator_and_an_autopilot_per_vehicle(tmp_path):
    from helisitl.run.plan import plan_run

    sc = parse_file("paper")
    plan = plan_run(sc, "paper", run_id="w", port=7447, log=tmp_path / "w.mcap", duration=5.0, seed=1, metadata={},
                    pair_env={"PIN": "pair"}, others_env={"PIN": "others"}, vehicles=(1, 2, 3))  # fmt: skip
    names = [c.name for c in plan.children]
    assert names == ["recorder", "autopilot-1", "autopilot-2", "autopilot-3", "simulator"]
    for k in (1, 2, 3):
        argv = plan.child(f"autopilot-{k}").argv
        assert argv[argv.index("--sysid") + 1] == str(k) and ("PIN", "pair") in plan.child(f"autopilot-{k}").env
    sim = plan.child("simulator")
    assert sim.argv[sim.argv.index("--vehicles") + 1] == "3" and ("PIN", "pair") in sim.env
    assert ("PIN", "others") in plan.child("recorder").env
    one = plan_run(sc, "paper", run_id="w", port=7447, log=tmp_path / "w.mcap", duration=5.0, seed=1, metadata={})
    assert [c.name for c in one.children] == ["recorder", "autopilot", "simulator"]  # one vehicle: as ever
    assert "--vehicles" not in one.child("simulator").argv and "--sysid" not in one.child("autopilot").argv


def test_the_recorder_counts_each_vehicles_lost_steps_by_its_own_stamps():
    from helisitl.core.wire_state import ODOMETRY_FIELDS
    from helisitl.logs.loss import SequenceGaps, StepGaps
    from helisitl.protocol import codec
    from helisitl.protocol import constants as c
    from helisitl.protocol.frames import FrameEncoder

    packers = {k: FrameEncoder(k, c.SIM_COMPID).packer("ODOMETRY").pack for k in (1, 2, 3)}
    steps, gaps, fields = StepGaps(4000), SequenceGaps(), np.zeros(ODOMETRY_FIELDS)
    for frame in range(10):  # the world's three vehicles share every stamp; vehicle 3's frame 6 never came
        for k in (1, 2, 3):
            packed = packers[k](codec.odometry_values(frame * 4000, fields))
            if not (k == 3 and frame == 6):
                steps.note(packed)
                gaps.note(packed)
    gaps.close()
    assert steps.lost_by_sysid() == {1: 0, 2: 0, 3: 1} and steps.lost == 1
    assert gaps.lost_by_sysid() == {1: 0, 2: 0, 3: 1}  # its sequence number skipped one too


@pytest.mark.parametrize(
    ("args", "problem"),
    [(["--vehicles", "0"], "a fleet of 1..64"), (["--vehicles", "2", "--sysid", "3"], "--sysid: a world's system ids")],
)
def test_heli_sim_refuses_a_world_it_cannot_fly_before_joining_the_bus(args, problem, capsys):
    from simulator import process

    assert process.main(["--run-id", "never", "--connect", "tcp/127.0.0.1:9", *args]) == 2
    assert problem in capsys.readouterr().err


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat.rpartition(")")[2].split()[1]), []).append(int(entry))
    out, todo = [], [root]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def _process_of(root: int, *words: str) -> int | None:
    for pid in _descendants(root):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if all(w.encode() in argv for w in words):
            return pid
    return None


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_killed_autopilot_of_a_real_world_stops_it_named_with_the_log_whole(tmp_path):
    """``heli-sitl run --vehicles 2`` on real processes; autopilot 2 is SIGKILLed in flight: the run ends (not
    hangs) with an error naming it, and the log is complete up to there with both vehicles' last states at the
    same simulated time (the world never ran one ahead of the other)."""
    import signal
    import time

    from fakes import decoded_frames

    from helisitl.protocol.constants import SIM_COMPID

    log = tmp_path / "world.mcap"
    run = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--vehicles", "2", "--duration", "600",
                            "--speed", "2", "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)  # fmt: skip
    try:
        deadline, pilot = time.monotonic() + 180, None
        while time.monotonic() < deadline and run.poll() is None:  # flying: the simulator is there
            pilot = _process_of(run.pid, "autopilot.process", "--sysid", "2")
            if pilot is not None and _process_of(run.pid, "simulator.process") is not None:
                break
            time.sleep(0.2)
        assert pilot is not None and run.poll() is None, "the world did not start"
        time.sleep(5.0)  # some simulated seconds of flight (at 2x)
        os.kill(pilot, signal.SIGKILL)
        _, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode != 0
    assert "autopilot-2" in stderr or "vehicle 2" in stderr, stderr[-3000:]
    last = {}
    for topic, _t, msg in decoded_frames(log, [f"/raw/{k}/{SIM_COMPID}/ODOMETRY" for k in (1, 2)]):
        last[int(topic.split("/")[2])] = msg.time_usec
    assert len(last) == 2 and min(last.values()) > 1_000_000, last  # both flew, more than a simulated second
    assert abs(last[1] - last[2]) <= 4000, last  # their last states: the same frame, or one apart
