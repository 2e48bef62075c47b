"""The controller interface (autopilot.api): discovery, parameters, and a misbehaving controller's failsafe."""

import math
import re

import numpy as np
import pytest

from autopilot import api, plugins
from autopilot.laws import gains as gains_mod
from autopilot.laws.controller import REF_SIZE
from helisitl.core.scenario import ScenarioError


class Hover(api.Controller):
    """Holds thrust m g, no torque; a parameter scales it."""

    parameters = {"scale": api.Parameter(1.0, 0.5, 2.0)}
    signals = ("seen",)

    def step(self, frame):
        self.publish("seen", frame.t)
        return (self.params["scale"] * self.vehicle.mass * self.vehicle.g, 0.0, 0.0, 0.0)


class Raises(Hover):
    def step(self, frame):
        raise RuntimeError("boom")


class ReturnsNaN(Hover):
    def step(self, frame):
        return (math.nan, 0.0, 0.0, 0.0)


class ReturnsHuge(Hover):
    def step(self, frame):
        return (1e39, 0.0, 0.0, 0.0)


class WrongShape(Hover):
    def step(self, frame):
        return (1.0, 2.0)


class Mutates(Hover):
    def step(self, frame):
        frame.meas[0] = 99.0
        return super().step(frame)


def _law(cls, **params):
    g = gains_mod.from_mapping({})
    reg = plugins._register(cls.__name__, cls, "test")
    return plugins.PluginLaw(reg, plugins.parameters_of(reg, params), plugins.vehicle_of(g)), g


def _frame_inputs():
    refs = np.zeros(REF_SIZE)
    refs[4:10], refs[10:16] = -10.0, 10.0
    return np.zeros(12), refs


def test_a_plain_controller_flies_limited_through_the_wire():
    law, g = _law(Hover, scale=2.0)
    meas, refs = _frame_inputs()
    assert law.step(0.5, meas, refs, 0.004, True, g) is None
    assert law.cmd[0] == pytest.approx(min(2.0 * g.mass * g.g, g.thrust_max), rel=1e-6)
    assert law.signal_values[0] == 0.5


@pytest.mark.parametrize(("cls", "kind", "said"), [
    (Raises, "raised", "raised RuntimeError: boom"), (ReturnsNaN, "not finite", "not finite"),
    (ReturnsHuge, "not finite", "beyond float32"), (WrongShape, "wrong shape", "shape (2,)"),
    (Mutates, "mutated inputs", "wrote into its inputs"),
])  # fmt: skip
def test_a_misbehaving_controller_is_a_named_counted_fault_not_an_exception(cls, kind, said):
    law, g = _law(cls)
    meas, refs = _frame_inputs()
    before = meas.copy()
    for _ in range(3):
        fault = law.step(0.0, meas, refs, 0.004, True, g)
        assert fault.startswith(f"controller {cls.__name__}:") and said in fault
    assert law.faults[kind] == 3
    assert np.array_equal(meas, before)  # the autopilot's own buffers are untouched


def test_parameters_outside_their_range_are_refused_with_the_reason():
    reg = plugins._register("Hover", Hover, "test")
    with pytest.raises(api.ControllerError, match=r"scale = 3 outside its range \[0.5, 2\]"):
        plugins.parameters_of(reg, {"scale": 3.0})
    with pytest.raises(api.ControllerError, match="unknown parameter 'gain'"):
        plugins.parameters_of(reg, {"gain": 1.0})
    law, _ = _law(Hover)
    with pytest.raises(api.ControllerError):
        law.set_parameter("scale", 0.1)
    assert law.params["scale"] == 1.0


def test_names_resolve_to_one_kind_of_registration():
    assert plugins.resolve("pid").built_in and plugins.resolve("proposed").label == "proposed"
    reg = plugins.resolve("tests.test_controller_api:Hover")
    assert reg.form == plugins.PLAIN and list(reg.parameters) == ["scale"]
    with pytest.raises(plugins.UnknownController, match="no attribute 'Nope'"):
        plugins.resolve("tests.test_controller_api:Nope")
    with pytest.raises(plugins.UnknownController, match="unknown controller 'nope'"):
        plugins.resolve("nope")
    with pytest.raises(api.ControllerError, match="neither"):
        plugins.resolve("math:pi")


IMPOSTOR = api.ShippedController({"law": 2}, {}, "not ours")


def test_the_shipped_controllers_are_interface_objects_registered_by_the_users_path(monkeypatch):
    from autopilot.laws import registry, shipped

    seen = []
    register = plugins._register
    monkeypatch.setattr(plugins, "_register", lambda *args: seen.append(args[0]) or register(*args))
    for name in ("proposed", "pid", *registry.NAMES):
        obj = shipped.SHIPPED[name]
        assert isinstance(obj, api.ShippedController) and obj.api_version == api.API_VERSION
        assert obj.selectors == registry.selectors(name) and obj.label == registry.LABELS[name]
        reg = plugins.resolve(name)
        assert reg.form == plugins.BUILT_IN and reg.target is obj and reg.parameters["h12"].doc == "PARAM_SET H12"
        assert isinstance(plugins.new_law(name), plugins.BuiltinLaw)
    # resolve, then new_law's resolve: the one path, for each name
    assert seen == [n for name in ("proposed", "pid", *registry.NAMES) for n in (name, name)]
    with pytest.raises(api.ControllerError, match="heli-sitl's own"):
        plugins.resolve("tests.test_controller_api:IMPOSTOR")  # a selector table cannot come from outside


def test_a_faulty_controller_in_process_holds_the_last_command_and_is_counted():
    from helisitl.run import inprocess, scenario

    sc = scenario.load("hover").with_controller("tests.test_controller_api:ReturnsNaN")
    log = inprocess.run(sc, duration=0.2)
    assert log.controller_faults["not finite"] == log.t.shape[0]
    assert not np.any(log.cmd)  # never a command: the held one is the start's zero


# -- in heli-autopilot: the failsafe holds the last command, says the fault, and the process answers on ------
class Flaky(Hover):
    """Good for the first frames, then one misbehaviour (the class attribute ``fault``) at every frame."""

    fault = "raises"

    def step(self, frame):
        if frame.t < 0.02:
            return super().step(frame)
        if self.fault == "raises":
            raise RuntimeError("boom")
        if self.fault == "nan":
            return (math.nan, 0.0, 0.0, 0.0)
        if self.fault == "huge":
            return (1e39, 0.0, 0.0, 0.0)
        if self.fault == "shape":
            return [[1.0, 2.0]]
        frame.refs[0] += 1.0  # "mutates"
        return super().step(frame)


class FlakyNaN(Flaky):
    fault = "nan"


class FlakyHuge(Flaky):
    fault = "huge"


class FlakyShape(Flaky):
    fault = "shape"


class FlakyMutates(Flaky):
    fault = "mutates"


@pytest.mark.parametrize(("cls", "kind", "said"), [
    (Flaky, "raised", "raised RuntimeError: boom"), (FlakyNaN, "not finite", "returned nan"),
    (FlakyHuge, "not finite", "beyond float32"), (FlakyShape, "wrong shape", "shape (1, 2)"),
    (FlakyMutates, "mutated inputs", "wrote into its inputs"),
])  # fmt: skip
def test_heli_autopilot_holds_the_last_command_says_and_counts_the_fault_and_answers_on(cls, kind, said):
    from test_hostile_autopilot import FakeBus, hover_fields, texts

    from autopilot import process
    from helisitl.core import scenario as scenario_core
    from helisitl.protocol import constants as c

    sc = scenario_core.parse_file("hover")
    bus = FakeBus()
    pilot = process.Autopilot(sc, bus, controller=f"tests.test_controller_api:{cls.__name__}")
    pilot.armed, pilot.mode = True, c.TRAJECTORY
    fields = hover_fields(sc)
    period = pilot.ctrl_period_us
    held = None
    for k in range(20):
        pilot.on_state_values(k * period, fields)
        if (k + 1) * period * 1e-6 < 0.02:
            held = pilot.controls.copy()  # the last good frame's command
    answers = bus.take("HIL_ACTUATOR_CONTROLS")
    assert len(answers) == 20  # every state answered: the process goes on
    assert held is not None and held[0] > 0 and np.array_equal(pilot.controls, held)
    assert [a.controls[0] for a in answers[-5:]] == [pytest.approx(held[0])] * 5
    said_texts = [t for t in texts(bus) if t.startswith("FAILSAFE controller")]
    assert len(said_texts) == 1 and f"controller tests.test_controller_api:{cls.__name__}" in said_texts[0]
    assert said in said_texts[0]
    assert pilot.law.faults[kind] == 20 - sum(1 for k in range(20) if k * period * 1e-6 < 0.02)
    assert pilot.ctrl_fault  # the HEARTBEAT says CRITICAL


def test_param_set_tunes_a_user_controller_in_flight_and_refuses_outside_its_range():
    from test_hostile_autopilot import MAV, FakeBus, received, texts

    from autopilot import process
    from helisitl.core import scenario as scenario_core
    from helisitl.protocol import constants as c

    bus = FakeBus()
    pilot = process.Autopilot(scenario_core.parse_file("hover"), bus, controller="tests.test_controller_api:Hover")

    def set_param(name: bytes, value: float) -> float:
        pilot.on_input(received(MAV.param_set_encode(1, 1, name, value, c.MAV_PARAM_TYPE_REAL32)))
        return bus.take("PARAM_VALUE")[-1].param_value

    assert set_param(b"SCALE", 1.5) == 1.5 and pilot.law.params["scale"] == 1.5
    assert set_param(b"SCALE", 3.0) == 1.5 and pilot.law.params["scale"] == 1.5
    assert any("param refused" in t and "scale = 3 outside its range [0.5, 2]" in t for t in texts(bus))
    assert set_param(b"H12", 3.0) == pytest.approx(3.0) and pilot.gains.h12 == 3.0  # the gains' as before
    pilot.on_input(received(MAV.param_request_list_encode(1, 1)))
    listed = bus.take("PARAM_VALUE")
    assert {v.param_count for v in listed} == {len(listed)}
    assert listed[-1].param_id == "SCALE" and listed[-1].param_index == len(listed) - 1


def test_heli_autopilot_logs_the_published_signals_in_one_heli_ctrl_user_per_frame():
    from test_hostile_autopilot import FakeBus, hover_fields

    from autopilot import process
    from helisitl.core import scenario as scenario_core
    from helisitl.protocol import codec
    from helisitl.protocol import constants as c

    sc = scenario_core.parse_file("hover")
    bus = FakeBus()
    pilot = process.Autopilot(sc, bus, controller="tests.test_controller_api:Hover")
    pilot.armed, pilot.mode = True, c.TRAJECTORY
    for k in range(3):
        pilot.on_state_values(k * pilot.ctrl_period_us, hover_fields(sc))
    decoded = [bus._decoder.decode(f) for f in bus.logged]
    logged = [m for m in decoded if m.get_type() == "HELI_CTRL_USER"]
    assert [m.time_usec for m in logged] == [k * pilot.ctrl_period_us for k in range(3)]  # one per frame
    assert [codec.ctrl_user_signals(m) for m in logged] == [{"seen": pytest.approx(k * pilot.ctrl_period_us * 1e-6)}
                                                             for k in range(3)]  # fmt: skip
    assert not [m for m in decoded if m.get_type() == "NAMED_VALUE_FLOAT"]


def test_a_signal_name_the_wire_cannot_carry_is_refused_when_loaded():
    class Long(Hover):
        signals = ("much_too_long_name",)

    class Comma(Hover):
        signals = ("e,x",)

    for bad in (Long, Comma):
        with pytest.raises(api.ControllerError, match="HELI_CTRL_USER"):
            plugins._register(bad.__name__, bad, "test")


class SlowAt(Hover):
    """Asks for more thrust every frame; frames 2 and 3 of a run take longer than the test's budget."""

    slow_frames, sleep_s = {2, 3}, 0.1  # far beyond the budgets below: a loaded machine's preemption is not one

    def reset(self):
        self.k = 0

    def step(self, frame):
        self.k += 1
        if self.k - 1 in self.slow_frames:
            self.take_long()
        return ((1.0 + 0.01 * self.k) * self.vehicle.mass * self.vehicle.g, 0.0, 0.0, 0.0)

    def take_long(self):
        import time

        time.sleep(self.sleep_s)


def test_an_overrun_in_heli_autopilot_holds_the_last_command_for_its_frame_said_once_counted_and_answered():
    from fakes import FakeBus, hover_fields, texts

    from autopilot import process
    from helisitl.core import scenario as scenario_core
    from helisitl.protocol import constants as c

    sc = scenario_core.parse_file("hover")
    bus = FakeBus()
    pilot = process.Autopilot(sc, bus, controller="tests.test_controller_api:SlowAt", controller_budget_s=0.03)
    pilot.armed, pilot.mode = True, c.TRAJECTORY
    thrusts = []
    for k in range(6):
        pilot.on_state_values(k * pilot.ctrl_period_us, hover_fields(sc))
        thrusts.append(pilot.controls[0])
    answers = bus.take("HIL_ACTUATOR_CONTROLS")
    assert [a.time_usec for a in answers] == [k * pilot.ctrl_period_us for k in range(6)]  # every state answered
    assert [a.controls[0] for a in answers] == pytest.approx(thrusts)
    assert thrusts[2] == thrusts[3] == thrusts[1]  # the late frames held frame 1's command
    assert thrusts[0] < thrusts[1] < thrusts[4] < thrusts[5]  # on time again: its own, not restarted (k went on)
    assert thrusts[4] == pytest.approx(thrusts[0] * (1 + 0.05) / (1 + 0.01), rel=1e-6)
    said = [t for t in texts(bus) if "overran" in t]
    assert len(said) == 1 and "controller tests.test_controller_api:SlowAt: overran its budget (" in said[0]
    assert "> 30.0 ms): last command held" in said[0]
    assert pilot.law.faults == {"overrun": 2} and not pilot.ctrl_fault  # counted; not a failsafe: no CRITICAL


class BurnsAt(SlowAt):
    """SlowAt whose late frames spend their time on the CPU (a busy loop), not asleep."""

    def take_long(self):
        import time

        spin_until = time.thread_time() + self.sleep_s
        while time.thread_time() < spin_until:
            pass


class Ramp(SlowAt):
    slow_frames = frozenset()  # never slow of its own


def _fly_six(controller: str, monkeypatch=None, wall_jump_s: float = 0.0):
    from fakes import FakeBus, hover_fields

    from autopilot import plugins, process
    from helisitl.core import scenario as scenario_core
    from helisitl.protocol import constants as c

    sc = scenario_core.parse_file("hover")
    pilot = process.Autopilot(sc, FakeBus(), controller=controller, controller_budget_s=0.03)
    pilot.armed, pilot.mode = True, c.TRAJECTORY
    if wall_jump_s:  # the host takes the CPU away during every step: the wall clock jumps, the thread's CPU not
        import time as real_time
        import types

        now = [real_time.perf_counter()]

        def jumping():
            now[0] += wall_jump_s
            return now[0]

        monkeypatch.setattr(plugins, "time", types.SimpleNamespace(perf_counter=jumping))
    thrusts = []
    for k in range(6):
        pilot.on_state_values(k * pilot.ctrl_period_us, hover_fields(sc))
        thrusts.append(pilot.controls[0])
    return pilot, thrusts


def test_a_step_late_by_its_own_cpu_time_is_an_overrun_and_held():
    pilot, thrusts = _fly_six("tests.test_controller_api:BurnsAt")
    assert thrusts[2] == thrusts[3] == thrusts[1] and thrusts[1] < thrusts[4]
    assert pilot.law.faults == {"overrun": 2}


def test_a_step_late_only_because_the_host_preempted_it_is_not_an_overrun(monkeypatch):
    # (a 20 us compiled step preempted for 4 ms on a loaded CI machine held its command, and the separate-process
    # run's metrics differed from the in-process run's)
    pilot, thrusts = _fly_six("tests.test_controller_api:Ramp", monkeypatch, wall_jump_s=0.1)  # 0.1 s > 0.03 s
    assert thrusts == sorted(thrusts) and len(set(thrusts)) == 6  # every frame flew its own command
    assert not pilot.law.faults


def test_in_process_an_overrun_is_counted_and_its_command_used_so_the_run_does_not_depend_on_the_load():
    from helisitl.run import inprocess, scenario

    sc = scenario.load("hover").with_controller("tests.test_controller_api:SlowAt")
    assert sc.control_dt_us * 1e-6 < SlowAt.sleep_s
    run = inprocess.run(sc, duration=0.1)
    # (>= : a frame preempted on a loaded machine is late too)
    assert run.controller_faults["overrun"] >= 2 and set(run.controller_faults) == {"overrun"}
    assert run.cmd[2, 0] > run.cmd[1, 0] and run.cmd[3, 0] > run.cmd[2, 0]  # the late commands flown


def test_heli_autopilot_refuses_a_budget_that_is_not_a_positive_time():
    from autopilot import options

    for bad in ("0", "-1", "inf", "nan"):
        a = options.build_parser().parse_args(["--scenario", "hover", "--controller-budget", bad])
        with pytest.raises(options.UsageError, match="--controller-budget must be a positive number"):
            options.resolve(a)


class SlowEvery(Hover):
    """Every step takes 10 ms, 2.5 times the hover scenario's control period."""

    def step(self, frame):
        import time

        time.sleep(0.010)
        return super().step(frame)


@pytest.mark.slow
def test_an_overrunning_controller_slows_a_speed_1_run_reported_and_every_state_is_answered(tmp_path):
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    from helisitl.logs import logread

    repo = Path(__file__).resolve().parents[1]
    log = tmp_path / "run.mcap"
    out = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration", "2",
                          "--speed", "1", "--controller", "tests.test_controller_api:SlowEvery", "--log", str(log)],
                         cwd=repo, env=dict(os.environ, PYTHONPATH=str(repo)), capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    rtf = float(re.search(r"achieved x([0-9.]+) real time", out.stdout)[1])
    assert rtf < 0.6  # 10 ms a 4 ms frame: simulated time waited for each step, and said so
    contents = logread.read(log)
    states, answers = (len(contents.raw(n)) for n in ("ODOMETRY", "HIL_ACTUATOR_CONTROLS"))
    assert states == answers == 2.0 / 0.004  # lockstep: one answer per state, to the end
    lines = [str(e.get("message")) for topic, entries in contents.json.items() if topic == "/log/autopilot"
             for _t, e in entries]  # fmt: skip
    assert any("controller tests.test_controller_api:SlowEvery: overran its period" in t for t in lines)
    assert any(re.search(r"controller faults: \d+ overrun", t) for t in lines)


def test_compare_sets_a_user_controllers_parameter_by_name_within_its_range(tmp_path, capsys):
    import json

    from helisitl.run import cli, compare, scenario

    name = "tests.test_controller_api:Hover"  # thrust = scale m g, scale in [0.5, 2]
    sc = scenario.load("hover")
    gains, params = compare.split_sets(sc, {f"{name}.scale": 1.5, "h12": 2.0}, (name, "pid"))
    assert gains == {"h12": 2.0} and params == {name: {"scale": 1.5}}
    refused = {
        f"{name}.scale": "scale = 3 outside its range [0.5, 2]",
        f"{name}.gain": "unknown parameter 'gain'",
        "pid.scale": "pid is a shipped controller",
        "other:X.scale": "not one of the compared controllers",
    }
    for key, why in refused.items():
        with pytest.raises(ScenarioError, match=re.escape(why)):
            compare.split_sets(sc, {key: 3.0}, (name, "pid"))
    args = ["compare", "--scenario", "hover", "--duration", "0.4", "--seeds", "1", "--jobs", "1", "--controllers", name]
    assert cli.main([*args, "--set", f"{name}.scale=3", "--log", str(tmp_path / "no")]) == 2
    assert "outside its range [0.5, 2]" in capsys.readouterr().err and not (tmp_path / "no").exists()
    peaks = {}
    for scale in (1.0, 1.5):
        out = tmp_path / f"s{scale}"
        assert cli.main([*args, "--set", f"{name}.scale={scale}", "--log", str(out)]) == 0
        peaks[scale] = json.loads((out / "metrics.json").read_text())["results"][name][0]["max_thrust_N"]
    vehicle = plugins.vehicle_of(sc.gains)
    assert peaks[1.0] == pytest.approx(vehicle.mass * vehicle.g, rel=1e-6)
    assert peaks[1.5] == pytest.approx(1.5 * peaks[1.0], rel=1e-6)  # the set value flew
