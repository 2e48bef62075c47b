"""The project's tests use the fixtures users get: the heli-sitl pytest plugin
(helisitl/testing/plugin.py, registered by the package's ``pytest11`` entry point ``heli-sitl``) provides
``heli``, ``heli_inprocess``, ``sitl``, ``module_sitl`` and ``udp_port``, and marks every test on
real processes ``slow`` (``pytest -m "not slow"`` is the quick loop).

No test is re-run on failure as a rule: an intermittent failure is a defect of the product or of the test.
Only a test whose assertion is itself a wall-clock bound carries ``@pytest.mark.flaky(reruns=1)``, with
its reason beside it."""

import os
import subprocess
import sys
import uuid

import pytest


@pytest.fixture(scope="session")
def paper_process_run(tmp_path_factory):
    """A 3 s paper run of the real processes (launcher, recorder, autopilot, simulator): (metrics, log)."""
    from helisitl.run import launcher, scenario

    sc = scenario.load("paper")
    path = tmp_path_factory.mktemp("process") / "paper3.mcap"
    m, log, _ = launcher.run(sc, "paper", duration=3.0, seed=1, speed=None, log_path=str(path), udp=None,
                             quiet=True)  # fmt: skip
    return m, log


@pytest.fixture(scope="module")
def hover():
    """The shipped hover scenario, parsed (the plain data both cores are built from)."""
    from helisitl.core import scenario

    return scenario.parse_file("hover")


@pytest.fixture
def pilot(hover):
    """An autopilot process on the hover, on a fake bus (tests/fakes.py): its handlers driven by hand."""
    from fakes import FakeBus

    from autopilot import process as ap_mod

    return ap_mod.Autopilot(hover, FakeBus())


@pytest.fixture
def bus_pair():
    """Two buses of one run, linked like two processes would be (a hub and a member on a free port)."""
    from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

    rid, port = f"pair-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, 1, 1, "a", BusConfig.hub(port)) as a, Bus(rid, 2, 1, "b", BusConfig.member(port)) as b:
        assert b.wait_for_peer("a", timeout=10) is not None
        yield a, b


@pytest.fixture
def hover_run(tmp_path):
    """``hover_run(duration, log, *args, env=None)`` starts ``heli-sitl run`` of the hover as a user would, for
    ``duration`` simulated s with its log at ``log`` (``args``: more options, ``env``: more variables), its
    temporary files under the test's ``tmp_path``; returns its Popen (stdout and stderr piped, as text). One the
    test leaves running (a timeout) is killed."""
    started = []

    def start(duration: float, log, *args: str, env: dict | None = None) -> subprocess.Popen:
        argv = [sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration", f"{duration:g}",
                "--log", str(log), *args]  # fmt: skip
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, TMPDIR=str(tmp_path), **(env or {})))  # fmt: skip
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
