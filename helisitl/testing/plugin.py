"""The pytest plugin of heli-sitl (entry point ``pytest11``, named ``heli-sitl``: active wherever the package is
installed; ``-p no:heli-sitl`` turns it off, ``-p heli-sitl`` loads it where plugin autoloading is off).

Fixtures (all waits and timeouts in simulated seconds, the simulator's SYSTEM_TIME only: any other is ignored):

    heli            a HeliRun (helisitl.testing.harness): recorder, autopilot and simulator as real
                    processes on an isolated bus (unique run id and port), the scenario loaded over
                    MAVLink, armed, flying; ``heli.vehicle`` (gcs.Vehicle), ``heli.log_path``,
                    ``heli.fly_until(t)``, ``heli.hold_within(s, Z=(lo, hi))``, ``heli.reached(seq)``,
                    ``heli.metrics()``; always torn down (also on failure, Ctrl-C, a killed pytest)
    heli_vehicle    heli.vehicle        heli_log    heli.log_path
    heli_inprocess  ``.fly(duration)`` -> a Flight: the same cores in this process (fast), with
                    ``.metrics``, ``.log``, ``.hold_within(between=(t0, t1), Z=(lo, hi))``
    heli_options    the resolved Options of the test
    heli_fleet      ``heli_fleet(n=3, **marker options)`` -> a HeliFleet (helisitl.testing.fleet): vehicles with
                    system ids 1..n flying on one isolated bus, one recorder; ``.vehicles`` (sysid ->
                    gcs.Vehicle), ``.fleet`` (gcs.Fleet), ``.url``/``.endpoint`` (the bus), ``.udp()`` (a bridge
                    serving all on one port), ``.udp_per_vehicle(base)``; one fleet per module and arguments (set
                    up once for the module's tests), torn down after the module's last test
    sitl, module_sitl, udp_port   an isolated bus and processes started by hand (harness.Sitl)

Options, by ini file (``heli_scenario = hover``), command line (``--heli-scenario hover``) and marker
(``@pytest.mark.heli(scenario="hover", seed=3)``); the marker wins over the command line, the
command line over the ini file: scenario, seed, speed (real time x, default lockstep), controller
(shipped, installed or ``package.module:attribute``: autopilot.plugins), duration (simulated s the
simulator runs at most), faults (``drop_state=T0:T1``: heli-sim withholds the state). Marker only:
``fly=False`` (connected, not armed, nothing loaded), ``sim_args``, ``autopilot_args``.

A failing test's report gets a section per run: the log path, the processes' status, the last
telemetry lines and STATUSTEXTs.

Fault injection hook: a fault name heli-sim does not know goes to ``pytest_heli_fault(run, name,
value)`` once the run is flying; a plugin (the hostile-input issue's injector) handles it and
returns True, e.g. by starting its injector with ``run.start(module, ...)`` on ``run.run_id``
(stopped with the run). Unhandled names fail the test.
"""

from __future__ import annotations

import pytest

from . import options as opts
from .fleet import HeliFleet
from .flight import Flight
from .harness import HeliRun, Sitl
from .options import Options

RUNS = pytest.StashKey[list]()
FLEETS = pytest.StashKey[dict]()  # module name -> its fleets (heli_fleet is module-scoped), for the failure report
MARKER_KEYS = {"scenario", "seed", "speed", "controller", "duration", "faults", "drop_state", "fly", "sim_args",
               "autopilot_args"}  # fmt: skip
PROCESS_FIXTURES = {"sitl", "module_sitl", "heli", "heli_vehicle", "heli_log", "heli_fleet"}
MODULE_FIXTURES = {"module_sitl", "heli_fleet"}  # one per module: its tests form one xdist group


class HeliHookSpecs:
    @pytest.hookspec(firstresult=True)
    def pytest_heli_fault(self, run, name, value):
        """Inject fault ``name=value`` into ``run`` (a flying HeliRun); return True if handled."""


def pytest_addhooks(pluginmanager):
    pluginmanager.add_hookspecs(HeliHookSpecs)


def pytest_addoption(parser):
    group = parser.getgroup("heli-sitl", "heli-sitl runs (simulated helicopter)")
    for name, help_text in (
        ("scenario", "scenario to fly: shipped name (hover, paper) or a TOML file (default hover)"),
        ("seed", "noise seed (default: the scenario's)"),
        ("speed", "real time times this factor (default: lockstep, as fast as it goes)"),
        ("controller", "controller by name: shipped, installed or package.module:attribute (default: the autopilot's)"),
        ("duration", "simulated seconds the simulator runs at most (default 600)"),
        ("faults", "fault injection, NAME=VALUE[,...], e.g. drop_state=1.0:1.6"),
    ):
        group.addoption(f"--heli-{name}", dest=f"heli_{name}", default=None, help=help_text)
        parser.addini(f"heli_{name}", help_text, default=None)


def pytest_configure(config):
    config.addinivalue_line("markers", "heli(scenario, seed, speed, controller, duration, faults, fly): "
                            "options of the heli-sitl run of this test")  # fmt: skip
    config.addinivalue_line("markers", "slow: integration tests on real processes and buses")
    try:
        config.stash[_BASE] = resolve(_configured(config), {})
    except ValueError as exc:
        raise pytest.UsageError(f"heli-sitl: {exc}") from None


_BASE = pytest.StashKey[Options]()


def _configured(config) -> dict:
    out = {}
    for key in ("scenario", "seed", "speed", "controller", "duration", "faults"):
        value = config.getoption(f"heli_{key}")
        if value is None:
            value = config.getini(f"heli_{key}")
        if value not in (None, ""):
            out[key] = value
    return out


def resolve(settings: dict, marker: dict, base: Options | None = None) -> Options:
    """Options from ``settings`` (strings from the ini file or command line) and then ``marker``'s
    keyword arguments; raises ValueError naming a bad one."""
    from helisitl.run import scenario as scenario_mod

    unknown = set(marker) - MARKER_KEYS
    if unknown:
        raise ValueError(f"unknown heli marker argument {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(MARKER_KEYS))})")  # fmt: skip
    merged = {**settings, **marker}
    o = base or Options()
    kw = {}
    if "scenario" in merged:
        kw["scenario"] = str(merged["scenario"])
        try:
            scenario_mod.resolve(kw["scenario"])
        except scenario_mod.ScenarioError as exc:
            raise ValueError(str(exc)) from None
    for key, kind in (("seed", int), ("speed", float), ("duration", float)):
        if merged.get(key) is not None:
            try:
                kw[key] = kind(merged[key])
            except (TypeError, ValueError):
                raise ValueError(f"{key}: expected a number, got {merged[key]!r}") from None
    if kw.get("speed") is not None and not kw["speed"] > 0:
        raise ValueError(f"speed must be positive, got {kw['speed']}")
    if "duration" in kw and not kw["duration"] > 0:
        raise ValueError(f"duration must be positive, got {kw['duration']}")
    if merged.get("controller") is not None:
        opts.check_controller(merged["controller"])
        kw["controller"] = merged["controller"]
    faults = list(o.faults)
    if "faults" in settings:
        faults = list(opts.parse_faults(settings["faults"]))
    if "faults" in marker:
        faults = list(opts.parse_faults(marker["faults"]))
    if "drop_state" in marker:
        faults.append(("drop_state", str(marker["drop_state"])))
    for name, value in faults:
        if name in opts.SIM_FAULTS:
            try:
                opts.check_sim_fault(name, value)
            except Exception as exc:  # noqa: BLE001 - argparse's error type, with the reason
                raise ValueError(f"fault {name}={value}: {exc}") from None
    kw["faults"] = tuple(faults)
    if "fly" in marker:
        kw["fly"] = bool(marker["fly"])
    for key in ("sim_args", "autopilot_args"):
        if key in marker:
            kw[f"extra_{key}"] = tuple(str(a) for a in marker[key])
    return o.with_(**kw)


@pytest.fixture
def heli_options(request) -> Options:
    marker = {}
    for mark in reversed(list(request.node.iter_markers("heli"))):  # the closest marker last: it wins
        if mark.args:
            raise pytest.UsageError("heli marker: keyword arguments only, e.g. @pytest.mark.heli(seed=3)")
        marker.update(mark.kwargs)
    try:
        return resolve({}, marker, request.config.stash[_BASE])
    except ValueError as exc:
        pytest.fail(f"heli-sitl: {exc}", pytrace=False)


@pytest.fixture
def heli(request, heli_options, tmp_path):
    """A flying run on real processes; torn down whatever happens."""
    run = HeliRun(request.node.name.split("[")[0], tmp_path / "heli", heli_options)
    request.node.stash.setdefault(RUNS, []).append(run)
    try:
        run.open()
        for name, value in heli_options.faults:
            if name not in opts.SIM_FAULTS and not request.config.hook.pytest_heli_fault(
                run=run, name=name, value=value
            ):
                known = ", ".join(opts.SIM_FAULTS)
                pytest.fail(f"heli-sitl: unknown fault {name!r} (known: {known}; others need an injector plugin "
                            "implementing pytest_heli_fault)", pytrace=False)  # fmt: skip
        yield run
    finally:
        run.close()


@pytest.fixture
def heli_vehicle(heli):
    return heli.vehicle


@pytest.fixture
def heli_log(heli):
    return heli.log_path


class InProcess:
    """``fly(duration=None)``: an in-process Flight of the test's options (default: the scenario's duration)."""

    def __init__(self, options: Options):
        self.options = options

    def fly(self, duration: float | None = None) -> Flight:
        if self.options.faults:
            pytest.fail("heli-sitl: fault injection needs the multi-process run (the heli fixture)", pytrace=False)
        return Flight(self.options, duration)


@pytest.fixture
def heli_inprocess(heli_options) -> InProcess:
    return InProcess(heli_options)


def _sitl(request, directory=None) -> Sitl:
    sitl = Sitl(request.node.name.split("[")[0], directory)
    request.addfinalizer(sitl.close)
    return sitl


@pytest.fixture
def sitl(request) -> Sitl:
    """An isolated bus (``sitl.bus()``, the hub) and processes started on it (``sitl.start(module,
    *args)``), killed at teardown."""
    return _sitl(request)


@pytest.fixture(scope="module")
def module_sitl(request) -> Sitl:
    """One isolated run shared by a module's tests (a vehicle set up once)."""
    return _sitl(request)


@pytest.fixture(scope="module")
def heli_fleet(request, tmp_path_factory):
    """``heli_fleet(n=3, scenario=..., seed=..., speed=...)``: a flying fleet of n vehicles (the keyword arguments
    as the heli marker's), the same one for the same arguments within a module; every one torn down at its end."""
    fleets: dict[tuple, HeliFleet] = {}

    def make(n: int = 3, **options) -> HeliFleet:
        key = (n, tuple(sorted(options.items())))
        if key not in fleets:
            try:
                resolved = resolve({}, options, request.config.stash[_BASE])
            except ValueError as exc:
                pytest.fail(f"heli-sitl: {exc}", pytrace=False)
            name = request.module.__name__.rsplit(".", 1)[-1]
            fleet = fleets[key] = HeliFleet(name, tmp_path_factory.mktemp(f"fleet{n}"), resolved, n)
            request.config.stash.setdefault(FLEETS, {}).setdefault(request.module.__name__, []).append(fleet)
            try:
                fleet.open()
            except BaseException:
                fleet.close()
                raise
        return fleets[key]

    try:
        yield make
    finally:
        for fleet in fleets.values():
            fleet.close()
        request.config.stash.get(FLEETS, {}).pop(request.module.__name__, None)


@pytest.fixture
def udp_port() -> int:
    return Sitl.free_udp_port()


def pytest_collection_modifyitems(items):
    """A test on real processes is slow, whether or not its module says so. The tests of a module
    sharing one ``module_sitl`` form one xdist group: with ``--dist loadgroup`` the vehicle is set
    up once, on one worker."""
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        if PROCESS_FIXTURES & names:
            item.add_marker(pytest.mark.slow)
        if MODULE_FIXTURES & names and item.module is not None:
            item.add_marker(pytest.mark.xdist_group(f"module_sitl:{item.module.__name__}"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if report.failed:
        fleets = item.config.stash.get(FLEETS, {}).get(getattr(item.module, "__name__", None), [])
        for run in [*item.stash.get(RUNS, []), *(fleets if "heli_fleet" in getattr(item, "fixturenames", ()) else [])]:
            try:
                text = run.report()
            except Exception as exc:  # noqa: BLE001 - never hide the test's own failure
                text = f"(no report: {exc!r})"
            report.sections.append((f"heli-sitl run {run.run_id} ({call.when})", text))
    return report
