"""Hostile input: unsafe references and parameters accepted, bad scenario files (sans-IO, fast).

Each test names the hostile input it covers and fails without the check it tests.
"""

import math
import time

import numpy as np
import pytest

from autopilot.laws import gain_parameters as params_mod
from autopilot.laws import gains as gains_mod
from autopilot.services import reference_table as refs_mod
from autopilot.services.parameter_protocol import ParameterService
from autopilot.services.reference_updates import ReferenceService
from helisitl.core import scenario as scenario_core
from helisitl.core import signals
from helisitl.core.signals import SignalError, parse
from helisitl.protocol import constants as c
from helisitl.protocol import dialect
from helisitl.protocol.codec import fields_from_row
from helisitl.run import cli

MAV = dialect.new_mav(c.GCS_SYSID, c.GCS_COMPID)
PAPER_TOML = scenario_core.SHIPPED / "paper.toml"


def received(encoded):
    """``encoded`` as the autopilot gets it: packed by a ground station, then decoded."""
    return MAV.decode(bytearray(encoded.pack(dialect.new_mav(c.GCS_SYSID, c.GCS_COMPID))))


def fields(text: str) -> tuple:
    """HELI_* signal fields (c, n, a, w, p) of a signal text, built by hand so that the ground
    station's own parser (which now refuses them too) does not stand in the way."""
    row = np.zeros(11)
    sig = _raw_terms(text)
    row[0], row[1] = sig[0], len(sig[1])
    for i, term in enumerate(sig[1]):
        row[2 + 3 * i : 5 + 3 * i] = term
    return fields_from_row(row)


def _raw_terms(text):
    table = {  # the signals, as (c, [(a, w, p)])
        "sin(1e308*t)": (0.0, [(1.0, 1e308, 0.0)]),
        "10 + sin(1e308*t)": (10.0, [(1.0, 1e308, 0.0)]),
        "-1 + 5*sin(40*pi*t)": (-1.0, [(5.0, 40 * math.pi, 0.0)]),
        "1e308 + 1e308*sin(t)": (1e308, [(1e308, 1.0, 0.0)]),
        "20 + 5*sin(40*pi*t)": (20.0, [(5.0, 40 * math.pi, 0.0)]),
    }
    if text in table:
        return table[text]
    return float(text), []


def fresh_references():
    return refs_mod.References.from_table(refs_mod.reference_table(scenario_core.parse_file("hover")))


def table_unchanged(refs, before):
    return not refs.pending and np.array_equal(refs.table, before)


# -- 1. exact signal checks (sampling every 50 ms would miss what lies between samples) ------------
def test_sin_1e308t_bound_is_refused_not_passed_as_nan():
    refs = fresh_references()
    before = refs.table.copy()
    result = refs.propose_boundary(c.AXIS_X, fields("-10"), fields("10 + sin(1e308*t)"), 0, 1_000_000)
    assert result == refs_mod.DENIED and "frequency" in refs.reason
    assert table_unchanged(refs, before)
    assert refs.propose_trajectory(c.AXIS_X, fields("sin(1e308*t)"), 0, 1_000_000) == refs_mod.DENIED
    assert table_unchanged(refs, before)


def test_lower_bound_reaching_4_against_upper_3_is_inverted():
    # -1 + 5 sin(40 pi t) is 0 at every 50 ms sample, and reaches 4 in between
    refs = fresh_references()
    before = refs.table.copy()
    assert refs.propose_boundary(c.AXIS_Z, fields("-1 + 5*sin(40*pi*t)"), fields("3"), 0, 0) == refs_mod.INVERTED
    assert table_unchanged(refs, before)
    # the loader sampled every 50 ms too: the same signal, and one within the frequency limit whose
    # peak touches the upper bound between the samples (lower < upper must hold at every t)
    with pytest.raises(scenario_core.ScenarioError, match=r"bounds\.X\.lower: frequency"):
        scenario_core.from_dict(_paper_with(bounds_X={"lower": f"-1 + 5*sin({40 * math.pi!r}*t)", "upper": "3"}))
    with pytest.raises(scenario_core.ScenarioError, match=r"bounds\.X: lower bound is not below"):
        scenario_core.from_dict(_paper_with(bounds_X={"lower": "-2 + 5*sin(10*t)", "upper": "3"}))


def test_huge_bound_that_evaluates_to_inf_is_refused():
    refs = fresh_references()
    before = refs.table.copy()
    result = refs.propose_boundary(c.AXIS_X, fields("-10"), fields("1e308 + 1e308*sin(t)"), 0, 0)
    assert result == refs_mod.DENIED and "limit" in refs.reason
    assert table_unchanged(refs, before)
    with pytest.raises(SignalError, match="limit"):
        parse("1e308 + 1e308*sin(t)")
    with pytest.raises(SignalError, match="limit"):
        parse(f"1 + {signals.MAX_MAGNITUDE}*sin(0.1*t)")  # |c| + sum |a| counts, not each coefficient alone
    with pytest.raises(SignalError, match="rad/s"):
        parse(f"sin({2 * signals.MAX_FREQUENCY}*t)")


def test_exact_margins_neither_sampled_nor_over_strict():
    refs = fresh_references()
    # the same sinusoid in both bounds cancels exactly: a 1 m gap at every time
    assert refs.propose_boundary(c.AXIS_X, *_pair((3.0, 2.0), (4.0, 2.0)), 0, 0) == refs_mod.ACCEPTED
    # opposite phases add: 6 - 2*2 = 2 m at the narrowest
    assert refs.propose_boundary(c.AXIS_Y, *_pair((-3.0, -2.0), (3.0, 2.0)), 0, 0) == refs_mod.ACCEPTED
    # 0.6 - 0.2 = 0.4 m at the narrowest, below MIN_WIDTH 0.5 m, whatever the sampling
    assert refs.propose_boundary(c.AXIS_Z, *_pair((0.0, 0.0), (0.6, 0.2)), 0, 0) == refs_mod.NO_MARGIN


def _pair(low, up, w=0.05):
    """Lower c + a sin(w t) and upper c + a sin(w t) as HELI_* fields."""
    rows = []
    for c0, a in (low, up):
        rows.append(fields_from_row(np.array([c0, 1.0, a, w, 0.0] + [0.0] * 6)))
    return rows


def test_mission_envelope_is_exact_between_samples():
    refs = fresh_references()
    # upper 20 + 5 sin(40 pi t): sampled every 0.1 s it never leaves 20; it reaches 25 (on main the
    # frequency was allowed; now it is refused, so build the row as it would have been in force)
    refs.table[refs_mod.REF_UP + 0] = np.array([20.0, 1.0, 5.0, 40 * math.pi, 0.0] + [0.0] * 6)
    lo, hi = refs.position_envelope(0)[0]
    assert hi == pytest.approx(25.0) and lo == pytest.approx(-50.0)


def test_refused_trajectory_and_boundary_say_why():
    svc = ReferenceService(fresh_references())
    sig = fields("sin(1e308*t)")
    replies, texts = svc.answer(received(MAV.heli_trajectory_encode(1, 1, 3, c.AXIS_X, 0, *sig)), 0)
    assert replies[0].fields["result"] == c.HELI_RESULT_DENIED
    assert texts and texts[0].severity == c.SEVERITY_WARNING and "rad/s" in texts[0].text
    low, up = fields("-1 + 5*sin(40*pi*t)"), fields("3")
    replies, texts = svc.answer(received(MAV.heli_boundary_encode(1, 1, 4, c.AXIS_Z, 0, *low, *up)), 0)
    assert replies[0].fields["result"] == c.HELI_RESULT_INVERTED
    assert "lower not below upper" in texts[0].text and "falls to -1" in texts[0].text


# -- 2. PARAM_SET through the loader's checks ("PARAM_SET skips the checks the scenario loader makes")
def param_set(svc, name: bytes, value: float):
    return svc.answer(received(MAV.param_set_encode(1, 1, name, value, c.MAV_PARAM_TYPE_REAL32)))


def test_param_set_k_rho1_100_is_refused_by_e18_and_answered_with_the_old_value():
    with pytest.raises(gains_mod.GainsError, match="E18"):  # what the loader says of the same value
        gains_mod.from_mapping({"k_rho1": 100.0})
    svc = ParameterService(gains_mod.from_mapping())
    svc.control_dt_s = 0.004  # the controller's period (autopilot.process sets it)
    before = svc.gains
    replies, texts = param_set(svc, b"K_RHO1", 100.0)
    assert svc.gains is before  # nothing changed
    assert [r.name for r in replies] == ["PARAM_VALUE"]
    value = replies[0].fields
    assert value["param_id"] == b"K_RHO1" and value["param_value"] == before.k_rho1
    assert value["param_index"] == params_mod.ORDER.index("K_RHO1")
    assert texts[0].severity == c.SEVERITY_WARNING and "E18" in texts[0].text
    # a value the loader accepts still goes through
    replies, texts = param_set(svc, b"K_RHO1", 3.0)
    assert svc.gains.k_rho1 == 3.0 and replies[0].fields["param_value"] == 3.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_param_set_non_finite_is_refused(value):
    # (already refused on main: kept so that the new checks cannot lose it)
    svc = ParameterService(gains_mod.from_mapping())
    before = svc.gains
    for name in (b"H12", b"USE_SPA", b"SPA_H_POS"):
        replies, texts = param_set(svc, name, value)
        assert svc.gains is before and replies[0].fields == svc.value(name.decode()).fields  # the unchanged value
        assert "finite" in texts[0].text


@pytest.mark.parametrize("name", [b"H11", b"H42", b"K_RHO2", b"K_RHO4"])
@pytest.mark.parametrize("value", [3.4e38, 1e30, 1e4])
def test_param_set_of_an_absurd_finite_gain_is_refused(name, value):
    # the 100k bus burst of test_hostile_flight: H11 = 3.4e38 and K_RHO4 = 1e30 were accepted (finite,
    # positive, E18 does not bound them), the controller's output went to inf and the vehicle was lost
    svc = ParameterService(gains_mod.from_mapping(), control_dt_s=0.004)
    before = svc.gains
    replies, texts = param_set(svc, name, value)
    assert svc.gains is before and replies[0].fields["param_value"] == params_mod.value(before, name.decode())
    assert texts[0].severity == c.SEVERITY_WARNING and f"at most {params_mod.GAIN_MAX:g}" in texts[0].text
    param_set(svc, name, 1.5)  # an in-flight retune still goes through
    assert params_mod.value(svc.gains, name.decode()) == 1.5


def test_k_rho_whose_euler_decay_diverges_is_refused_and_a_switch_takes_0_or_1():
    svc = ParameterService(gains_mod.from_mapping(), control_dt_s=0.004)
    before = svc.gains
    _, texts = param_set(svc, b"K_RHO4", 600.0)  # k dt = 2.4: rho4 += -k rho4 dt diverges
    assert svc.gains is before and "k_rho4" in texts[0].text and "diverges" in texts[0].text
    for value in (-1e30, 3.4e38, 0.5, 2.0):  # bool(round(v)) took -1e30 as "on"
        _, texts = param_set(svc, b"USE_SPA", value)
        assert svc.gains is before and "0 or 1" in texts[0].text
    param_set(svc, b"USE_SPA", 0.0)
    assert svc.gains.use_spa is False


def test_gains_whose_run_time_filter_diverges_are_refused_at_load_and_in_flight(monkeypatch):
    # the R2 low-pass of D_hat, Euler at the controller period: w dt = 600 * 0.004 = 2.4 >= 2 diverges
    sc = scenario_core.from_dict(_paper_with(controller_hodo_filter1=600.0))
    with pytest.raises(scenario_core.ScenarioError, match="hodo_filter1"):
        gains_mod.from_scenario(sc)
    gains = gains_mod.from_mapping()
    with pytest.raises(gains_mod.GainsError, match="hodo_filter1"):
        gains_mod.check(gains._replace(hodo_filter1=600.0), dt=0.004)
    # in flight: a filter gain made settable is refused by the same check at the service's period
    monkeypatch.setattr(params_mod, "SETTABLE", params_mod.SETTABLE | {"HODO_FILTER1"})
    svc = ParameterService(gains, control_dt_s=0.004)
    replies, texts = param_set(svc, b"HODO_FILTER1", 600.0)
    assert svc.gains is gains and replies[0].fields["param_value"] == pytest.approx(gains.hodo_filter1)
    assert "diverges" in texts[0].text
    param_set(svc, b"HODO_FILTER1", 100.0)  # w dt = 0.4: stable
    assert svc.gains.hodo_filter1 == 100.0


# -- 3. pending updates capped ("Pending updates are unbounded; with 2,000 pending ... 0.62 s") -------
def test_pending_updates_are_capped_and_the_envelope_stays_cheap():
    refs = fresh_references()
    results = [refs.propose_boundary(c.AXIS_X, fields(str(-40.0 - k % 7)), fields("40"), 10_000_000 + k, 0, seq=k)
               for k in range(2000)]  # fmt: skip
    assert len(refs.pending) <= 64  # the documented cap (main kept all 2,000)
    assert results[: refs_mod.MAX_PENDING] == [refs_mod.ACCEPTED] * refs_mod.MAX_PENDING
    assert set(results[refs_mod.MAX_PENDING :]) == {refs_mod.DENIED} and "waiting" in refs.reason
    assert len(refs.pending) == refs_mod.MAX_PENDING
    assert refs.propose_trajectory(c.AXIS_Z, fields("-10"), 20_000_000, 0) == refs_mod.DENIED
    # an update for now does not wait, so the full queue does not block it
    assert refs.propose_boundary(c.AXIS_Y, fields("-30"), fields("30"), 0, 0) == refs_mod.ACCEPTED
    assert refs.table[refs_mod.REF_LOW + 1, 0] == -30.0 and len(refs.pending) == refs_mod.MAX_PENDING
    # nor can a far-future update hold a place (uint64 activation times from the wire)
    refs2 = fresh_references()
    assert refs2.propose_boundary(c.AXIS_X, fields("-40"), fields("40"), 2**64 - 1, 0) == refs_mod.DENIED
    assert refs2.pending == []
    # the mission check's envelope with the queue full: exact, and a small cost (CPU time, generous)
    assert refs.position_envelope(0)[0] == (-50.0, 50.0)
    start = time.process_time()
    for _ in range(10):
        refs.position_envelope(0)
    assert (time.process_time() - start) / 10 < 0.05


# -- 4. scenario files ("duration 1e9 raises MemoryError; TOML nested 500 deep raises RecursionError")
def _paper_with(**changes) -> dict:
    """The paper scenario as a dict with ``table_key=value`` changes (``bounds_X`` -> [bounds] X)."""
    import tomllib

    raw = tomllib.loads(PAPER_TOML.read_text())
    for name, value in changes.items():
        table, key = name.split("_", 1)
        raw.setdefault(table, {})[key] = value
    return raw


def test_duration_1e9_is_a_clear_error_not_memory_error():
    with pytest.raises(scenario_core.ScenarioError, match=r"run\.duration: must lie in"):
        scenario_core.from_dict(_paper_with(run_duration=1e9))
    scenario_core.from_dict(_paper_with(run_duration=scenario_core.MAX_DURATION_S))  # the cap itself loads


def test_toml_nested_500_deep_is_a_clear_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text(PAPER_TOML.read_text() + "\n[extra]\nx = " + "[" * 500 + "]" * 500 + "\n")
    with pytest.raises(scenario_core.ScenarioError, match="nested too deeply") as info:
        scenario_core.load(str(path))
    assert str(path) in str(info.value)


def test_cli_exits_with_a_message_for_a_deep_or_huge_scenario(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "{a = " * 500 + "1" + "}" * 500 + "\n")
    long = tmp_path / "long.toml"
    long.write_text(PAPER_TOML.read_text().replace("duration = 180.0", "duration = 1e9"))
    for path, problem in ((deep, "nested too deeply"), (long, "run.duration")):
        assert cli.main(["run", "--scenario", str(path), "--in-process"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("heli-sitl: ") and problem in err and "Traceback" not in err
    # the command line's --duration has the same limit (the in-process loop allocated it all)
    assert cli.main(["run", "--scenario", "hover", "--in-process", "--duration", "1e9"]) == 2
    assert "--duration: must lie in" in capsys.readouterr().err


def test_a_gain_override_the_processes_would_not_fly_is_refused_not_ignored(capsys, monkeypatch):
    from helisitl.run import launcher

    monkeypatch.setattr(launcher, "run", lambda *a, **k: pytest.fail("the processes were started"))
    assert cli.main(["run", "--scenario", "paper", "--set", "h12=3", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("heli-sitl: --set: in-process only") and "Traceback" not in err


@pytest.mark.parametrize(
    "change, key",
    [
        ({"vehicle_mass": 1e308}, "vehicle.mass"),
        ({"vehicle_g": 1e300}, "vehicle.g"),
        ({"vehicle_inertia": [358.4, 1e300, 601.4]}, "vehicle.inertia"),
        ({"run_dt": 10.0}, "run.dt"),
        ({"run_duration": 1e6, "run_dt": 1e-6}, "run.duration"),
        ({"run_seed": 2**70}, "run.seed"),
        ({"initial_position": [1e300, 0.0, 0.0]}, "initial.position"),
        ({"initial_attitude_deg": [0.0, 90.0, 0.0]}, "initial.attitude_deg"),
        ({"initial_rates_deg": [0.0, 0.0, 1e9]}, "initial.rates_deg"),
        ({"actuators_thrust_max": 1e300, "actuators_thrust_fullscale": 1e300}, "actuators"),
        ({"disturbance_gv": [0.03, 0.1, 1e300, 0.006, 0.6]}, "disturbance.gv"),
        ({"disturbance_d1": ["sin(1e308*t)", "0", "0"]}, "disturbance.d1[0]"),
        ({"trajectory_X": "1e308 + 1e308*sin(t)"}, "trajectory.X"),
    ],
)
def test_other_numeric_fields_have_sane_limits(change, key):
    with pytest.raises(scenario_core.ScenarioError, match=key.replace(".", r"\.").replace("[", r"\[")):
        scenario_core.from_dict(_paper_with(**change))


def test_a_binary_or_oversized_file_is_a_clear_error(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00[run]")
    with pytest.raises(scenario_core.ScenarioError, match="not UTF-8"):
        scenario_core.load(str(binary))
    big = tmp_path / "big.toml"
    big.write_text(PAPER_TOML.read_text() + "#" * (scenario_core.MAX_FILE_BYTES + 1))
    with pytest.raises(scenario_core.ScenarioError, match="larger than"):
        scenario_core.load(str(big))


def test_shipped_scenarios_pass_the_exact_checks():
    for name in ("paper", "hover"):
        sc = scenario_core.load(name)
        refs = refs_mod.References.from_table(refs_mod.reference_table(sc))
        for i, axis in enumerate(scenario_core.AXES):
            lower, upper = refs.boundary_fields(i)
            assert refs.check_boundary(i, lower, upper, 0, 0) == refs_mod.ACCEPTED, (name, axis)
