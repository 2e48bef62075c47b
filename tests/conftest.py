"""Fixtures shared by test modules."""

import pytest


@pytest.fixture(scope="session")
def paper_process_run(tmp_path_factory):
    """A 3 s paper run of the real processes (launcher, recorder, autopilot, simulator): (metrics, log)."""
    from helisitl import launcher, scenario

    sc = scenario.load("paper")
    path = tmp_path_factory.mktemp("process") / "paper3.mcap"
    m, log, _ = launcher.run(sc, "paper", duration=3.0, seed=1, speed=None, log_path=str(path), udp=None,
                             quiet=True)  # fmt: skip
    return m, log
