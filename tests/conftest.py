"""Shared fixtures: an isolated bus per test (unique run id, its own port) and the processes
started on it, always torn down, whatever the test does.

    def test_x(sitl):
        with sitl.bus() as bus:                        # the hub; the processes connect to it
            ap = sitl.start("autopilot.process", "--scenario", "hover")
            ...

Integration tests (real processes, a bus, seconds of wall time) are marked ``slow``:
``pytest -m "not slow"`` is the quick loop.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import uuid

import pytest

from helisitl.protocol.constants import GCS_COMPID, GCS_SYSID
from helisitl.transport import bus as busmod


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sitl:
    """One isolated run: a run id no other test uses, a free TCP port for its hub, its processes."""

    def __init__(self, tag: str):
        self.run_id = f"{tag}-{uuid.uuid4().hex[:8]}"
        self.port = busmod.free_tcp_port()
        self.procs: list[subprocess.Popen] = []

    free_udp_port = staticmethod(free_udp_port)

    @property
    def member(self) -> list[str]:
        """The bus arguments of a process that joins this run's hub."""
        return busmod.BusConfig.member(self.port).to_args()

    def bus(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, name: str = "test") -> busmod.Bus:
        """The hub of this run (a context manager): open it before the processes start."""
        return busmod.Bus(self.run_id, sysid, compid, name, busmod.BusConfig.hub(self.port))

    def start(self, module: str, *args: str, capture: bool = False) -> subprocess.Popen:
        """``python -m module --run-id RUN ... (member of the hub)``; killed at teardown."""
        out = subprocess.PIPE if capture else None
        proc = subprocess.Popen([sys.executable, "-m", module, "--run-id", self.run_id, *self.member, *args],
                                stdout=out, stderr=out, text=True)  # fmt: skip
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            proc.kill()
            proc.wait()
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


def _sitl(request):
    sitl = Sitl(request.node.name.split("[")[0][-16:].strip("_") or "test")
    request.addfinalizer(sitl.close)
    return sitl


def pytest_collection_modifyitems(items):
    """A test on real processes is slow, whether or not its module says so."""
    for item in items:
        if {"sitl", "module_sitl"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def sitl(request) -> Sitl:
    return _sitl(request)


@pytest.fixture(scope="module")
def module_sitl(request) -> Sitl:
    """One run shared by a module's tests (a vehicle set up once)."""
    return _sitl(request)


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture(scope="session")
def paper_process_run(tmp_path_factory):
    """A 3 s paper run of the real processes (launcher, recorder, autopilot, simulator): (metrics, log)."""
    from helisitl.run import launcher, scenario

    sc = scenario.load("paper")
    path = tmp_path_factory.mktemp("process") / "paper3.mcap"
    m, log, _ = launcher.run(sc, "paper", duration=3.0, seed=1, speed=None, log_path=str(path), udp=None,
                             quiet=True)  # fmt: skip
    return m, log
