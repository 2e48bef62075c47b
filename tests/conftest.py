"""The project's tests use the fixtures users get: the heli-sitl pytest plugin
(helisitl/run/pytest_plugin.py, registered by the package's ``pytest11`` entry point) provides
``heli``, ``heli_inprocess``, ``sitl``, ``module_sitl`` and ``udp_port``, and marks every test on
real processes ``slow`` (``pytest -m "not slow"`` is the quick loop)."""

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


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    """A test on real processes that fails is flown once more before it counts (pytest-rerunfailures).

    Real processes on a 2-core machine share it with the test run itself (``-n 2``); a few of these
    tests depend on wall-clock scheduling (a Ctrl-C while processes start, an exact frame count when a
    state is re-sent) and failed about once per full run under load. A failure that repeats fails the
    run; the unit tests are never rerun."""
    for item in items:
        if item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=1))
