"""One run plan and one child supervisor for ``heli-sitl run`` and the test harness: the plan says what each
child runs and in which order, the supervisor tells an exited, stopped or lost child from a running one."""

import json
import os
import signal
import time

import pytest

from helisitl.protocol.constants import EXIT_LOST
from helisitl.run import plan as plan_mod
from helisitl.run import scenario
from helisitl.run.supervisor import STOPPED_S, ChildFailed, ChildSpec, Supervisor
from helisitl.testing.harness import HeliRun
from helisitl.testing.options import Options


def _plan(tmp_path, **kw):
    sc = scenario.load("hover")
    meta = plan_mod.run_metadata(sc, "hover", seed=1, duration=5.0, speed=None, controller="proposed")
    return plan_mod.plan_run(sc, "hover", run_id="r-1", port=7447, log=tmp_path / "run.mcap", duration=5.0, seed=1,
                             metadata=meta, **kw)  # fmt: skip


def test_the_plan_brings_up_recorder_autopilot_simulator_and_places_only_the_pair(tmp_path):
    plan = _plan(tmp_path, env={"K": "1"}, pair_env={"CPUS": "1"}, others_env={"CPUS": "0"}, speed=2.0)
    assert [c.name for c in plan.children] == ["recorder", "autopilot", "simulator"]
    recorder, sim = plan.child("recorder"), plan.child("simulator")
    argv = list(recorder.argv)
    assert argv[argv.index("--stop-when-gone") + 1] == "launcher"
    assert json.loads(argv[argv.index("--meta-json") + 1])["mode"] == "lockstep"  # the metadata as given
    assert dict(sim.env) == {"K": "1", "CPUS": "1"} and dict(recorder.env) == {"K": "1", "CPUS": "0"}
    assert list(sim.argv[sim.argv.index("--speed") :][:2]) == ["--speed", "2.0"]
    with pytest.raises(KeyError, match="no child 'gcs'"):
        plan.child("gcs")


def test_the_harness_plans_the_launchers_run_with_its_hub_and_the_tests_arguments(tmp_path):
    run = HeliRun("plan", tmp_path, Options(scenario="hover", seed=3, faults=(("drop_state", "1:2"),),
                                            extra_sim_args=("--resend", "0.02")))  # fmt: skip
    plan = run.plan()
    sim = list(plan.child("simulator").argv)
    assert sim[sim.index("--seed") + 1] == "3" and sim[sim.index("--drop-state") + 1] == "1:2" and "--resend" in sim
    recorder = list(plan.child("recorder").argv)
    assert recorder[recorder.index("--stop-when-gone") + 1] == "pytest"
    assert plan.metadata["source"] == "pytest" and plan.log == run.log_path
    assert "--controller" not in plan.child("autopilot").argv  # "proposed" or none: the scenario's controller


def _module(tmp_path, name: str, code: str) -> ChildSpec:
    (tmp_path / f"{name}.py").write_text(code)
    path = os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])
    return ChildSpec(name, (name,), (("PYTHONPATH", path),))


def test_the_supervisor_fails_a_stopped_child_after_stopped_s_and_lets_the_simulator_finish_lost(tmp_path):
    supervisor = Supervisor(tmp_path / "out")
    sleeper = supervisor.start(_module(tmp_path, "sleeper", "import time\ntime.sleep(60)\n"))
    lost = _module(tmp_path, "lost", f"raise SystemExit({EXIT_LOST})\n")
    lost = supervisor.start(ChildSpec("simulator", lost.argv, lost.env))  # a simulator that lost its vehicle
    try:
        lost.proc.wait(60)
        assert lost.status() == "lost"
        os.kill(sleeper.proc.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 10
        while sleeper.status() != "stopped" and time.monotonic() < deadline:
            time.sleep(0.01)
        now = time.monotonic()
        supervisor.check(now)  # the first look that sees it stopped starts the clock; the lost simulator is fine
        supervisor.check(now + STOPPED_S / 2)
        with pytest.raises(ChildFailed, match=r"sleeper \(pid \d+\) is stopped \(SIGSTOP\), for 1.0 s"):
            supervisor.check(now + STOPPED_S)
    finally:
        supervisor.stop_in_reverse(timeout=5.0)
    assert sleeper.poll() is not None  # stopped, even while SIGSTOPped (SIGCONT with the SIGINT)
