"""The pytest plugin as users get it: the README's example in a fresh directory outside the
repository, a failing example's report, Ctrl-C (and a killed pytest) leaving nothing behind,
and the options by ini file, command line and marker."""

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helisitl.run import pytest_plugin, testing

ROOT = Path(__file__).resolve().parents[1]
pytest_plugins = ["pytester"]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Testing your controller with pytest", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def clean_env() -> dict:
    """The environment of a user's shell: no xdist worker or pytest variables of this run."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "HELI_GUARD"))}


def run_pytest(directory: Path, *args: str, timeout: float = 540) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--basetemp",
                           str(directory / "tmp"), *args], cwd=directory, capture_output=True, text=True,
                          timeout=timeout, env=clean_env())  # fmt: skip


def test_the_readme_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    command = next(line.strip() for line in readme.splitlines() if "pip install -e '.[test]'" in line)
    assert command.endswith(".venv/bin/pytest -n 2")
    assert (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1] == command


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_readme_example_passes_in_a_fresh_directory_and_a_too_tight_bound_fails_with_the_report(tmp_path):
    example = readme_example()
    assert 10 <= len(example.strip().splitlines()) <= 20
    (tmp_path / "test_hover.py").write_text(example)
    tight = example.replace("phi=(-5, 5)", "phi=(-0.2, 0.2)")
    assert tight != example
    (tmp_path / "test_tight.py").write_text(tight)
    assert ROOT not in tmp_path.parents and not (tmp_path.parent / "conftest.py").exists()  # a user's directory
    result = run_pytest(tmp_path, "-q", "--deselect", "test_tight.py::test_hover_in_process")
    out = result.stdout
    assert result.returncode == 1, out + result.stderr
    assert re.search(r"1 failed, 2 passed", out), out
    assert "test_tight.py::test_hover_holds_10_m" in out and "test_hover.py" not in out.split("short test summary")[1]
    assert re.search(r"phi = -?[\d.]+ outside \[-0.2, 0.2\] at t=", out), out
    section = out.split("heli-sitl run ", 1)[1]
    log = Path(re.search(r"log: (\S+\.mcap)", section).group(1))
    assert log.exists() and log.stat().st_size > 10_000  # the log of the failed run, finished
    telemetry = re.findall(r"^  t=[\d.]+s pos=\(.*\) vel=\(.*\) att=\(.*\)deg mode=trajectory armed$", section, re.M)
    assert len(telemetry) >= 5, section
    assert "last STATUSTEXT:" in section


def processes_with(text: str) -> dict[int, str]:
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            out[int(entry.name)] = cmdline
    return out


LONG_TEST = """
import os, pathlib, pytest

@pytest.mark.heli(scenario="hover", duration=5000)
def test_flies_for_long(heli):
    pathlib.Path(os.environ["RUN_ID_FILE"]).write_text(heli.run_id)
    heli.fly_until(4000.0, timeout_sim=5000.0)
"""


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_interrupting_pytest_mid_test_leaves_no_process_behind(tmp_path, how):
    (tmp_path / "test_long.py").write_text(LONG_TEST)
    marker = tmp_path / "run_id"
    env = dict(clean_env(), RUN_ID_FILE=str(marker))
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--basetemp",
                             str(tmp_path / "tmp")], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 300
        while not marker.exists() or not marker.read_text():
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.2)
        run_id = marker.read_text()
        assert len(processes_with(run_id)) == 3  # recorder, autopilot, simulator
        time.sleep(1.0)
        os.kill(proc.pid, how)  # pytest only, not its group: the plugin's teardown or the death signal acts
        out = proc.communicate(timeout=120)[0]
        if how == signal.SIGINT:
            assert "KeyboardInterrupt" in out, out
        deadline = time.monotonic() + 5.0
        while processes_with(run_id) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert processes_with(run_id) == {}
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_options_come_from_the_ini_file_the_command_line_and_the_marker(pytester):
    pytester.makeini("[pytest]\nheli_seed = 7\nheli_speed = 2\n")
    pytester.makepyfile(
        """
        import pytest

        def test_defaults(heli_options):
            assert (heli_options.scenario, heli_options.seed, heli_options.speed) == ("paper", 7, 2.0)
            assert heli_options.faults == (("drop_state", "1.0:1.5"),)

        @pytest.mark.heli(seed=3, drop_state="2:2.5", fly=False)
        def test_marker_wins(heli_options):
            assert (heli_options.scenario, heli_options.seed, heli_options.fly) == ("paper", 3, False)
            assert heli_options.faults == (("drop_state", "1.0:1.5"), ("drop_state", "2:2.5"))
        """
    )
    result = pytester.runpytest("--heli-scenario", "paper", "--heli-faults", "drop_state=1.0:1.5", "-p", "no:xdist")
    result.assert_outcomes(passed=2)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--heli-controller", "nosuch"], "unknown controller 'nosuch' (known: proposed"),
        (["--heli-scenario", "nowhere"], "nowhere: no such scenario file"),
        (["--heli-faults", "drop_state=2:1"], "fault drop_state=2:1: need 0 <= T0 < T1"),
        (["--heli-speed", "-1"], "speed must be positive"),
    ],
)
def test_a_bad_option_is_one_clear_usage_error(pytester, args, message):
    pytester.makepyfile("def test_nothing():\n    pass\n")
    result = pytester.runpytest(*args, "-p", "no:xdist")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    assert message in result.stderr.str()


def test_a_bad_marker_fails_its_test_and_names_the_problem(pytester):
    pytester.makepyfile(
        """
        import pytest

        @pytest.mark.heli(sed=3)
        def test_typo(heli_options):
            pass
        """
    )
    result = pytester.runpytest("-p", "no:xdist")
    result.assert_outcomes(errors=1)
    result.stdout.fnmatch_lines(["*unknown heli marker argument sed*"])


def test_in_process_flight_helpers_report_the_first_sample_outside(heli_inprocess):
    flight = heli_inprocess.fly(8.0)
    flight.hold_within(between=(5.0, 8.0), Z=(-10.2, -9.8))
    with pytest.raises(AssertionError, match=r"Z = -9\.\d+ outside \[-10\.2, -9\.8\] at t=0\.000 s"):
        flight.hold_within(between=(0.0, 8.0), Z=(-10.2, -9.8))
    with pytest.raises(AssertionError, match="before 20 s"):
        flight.hold_within(between=(5.0, 20.0), Z=(-10.2, -9.8))
    with pytest.raises(ValueError, match="unknown quantity"):
        flight.hold_within(between=(5.0, 8.0), height=(9, 11))


def test_faults_parse_and_only_the_simulator_s_go_to_heli_sim():
    faults = testing.parse_faults("drop_state=1.0:1.6, bus_delay=5ms")
    assert faults == (("drop_state", "1.0:1.6"), ("bus_delay", "5ms"))
    assert testing.fault_args(faults) == ["--drop-state", "1.0:1.6"]
    with pytest.raises(ValueError, match="NAME=VALUE"):
        testing.parse_faults("drop_state")
    assert pytest_plugin.resolve({}, {"faults": {"drop_state": "1:2"}}).faults == (("drop_state", "1:2"),)


@pytest.mark.timeout(300)
@pytest.mark.heli(scenario="hover", seed=2, drop_state="3.0:3.3")
def test_the_heli_fixture_flies_a_mission_through_a_state_dropout(heli):
    """The fixture as the project's own integration test: a fault from the marker, a waypoint reached,
    the metrics of the run so far, and the run's STATUSTEXTs kept for the report."""
    from gcs import MissionItem

    heli.fly_until(5.0)
    assert any(t.split("] ", 1)[1].startswith("FAILSAFE no state") for t in heli.vehicle.status_tail)
    heli.vehicle.mission.upload([MissionItem.waypoint(2.0, 0.0, -10.0, radius=0.3)])
    heli.vehicle.action.set_mode("mission")
    reached_at = heli.reached(0, timeout_sim=30.0)
    assert math.dist(heli.vehicle.telemetry.position(), (2.0, 0.0, -10.0)) < 0.5 and reached_at > 5.0
    m = heli.metrics()
    assert 5.0 <= m["duration_s"] and not m["lost"] and m["Z"]["violation_time_s"] == 0.0
    assert heli.log_path.exists() and heli.run_id in heli.report()


@pytest.mark.slow
@pytest.mark.heli(scenario="hover", duration=60)
def test_the_fixtures_waits_run_on_the_simulators_clock_only(heli):
    from helisitl.protocol import dialect
    from helisitl.protocol.constants import AUTOPILOT_COMPID, SIM_COMPID

    mod = dialect.load()
    heli.fly_until(1.0)
    keys = (
        (77, 1),
        (1, AUTOPILOT_COMPID),
        (2, SIM_COMPID),
    )  # a stranger, the autopilot's key, another system's simulator
    for _ in range(20):
        for sysid, compid in keys:
            frame = mod.MAVLink_system_time_message(4_010_126_628_201_134, 0).pack(mod.MAVLink(None, sysid, compid))
            heli._bus.publish_frame("SYSTEM_TIME", bytes(frame), sysid=sysid, compid=compid)
    t0 = heli.time()
    heli.fly_until(t0 + 1.0)  # main: returned at once, at t = 4e12 s
    heli.hold_within(0.5, Z=(-10.5, -9.5))
    assert t0 + 1.5 <= heli.time() < heli.options.duration  # lockstep runs ahead of a loaded test: no tighter
    assert heli.vehicle.ignored_clock == 20 * len(keys)
