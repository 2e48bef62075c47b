"""Scenario files and signal text: parsed safely, rejected clearly."""

import math

import pytest

from helisitl.core.signals import Signal, SignalError, parse
from helisitl.run import scenario
from helisitl.run.scenario import ScenarioError


def test_signal_text_parses_to_sum_of_sinusoids():
    s = parse("3 + 0.6*cos(0.02*t) - 1*sin(0.2*t)")
    for t in (0.0, 1.3, 77.0):
        assert s(t) == pytest.approx(3 + 0.6 * math.cos(0.02 * t) - math.sin(0.2 * t), abs=1e-12)
    assert parse("-12 - 10*cos(0.1*t + 2) - 2*sin(0.05*t)")(4.0) == pytest.approx(
        -12 - 10 * math.cos(0.1 * 4 + 2) - 2 * math.sin(0.05 * 4), abs=1e-12
    )
    assert parse("sin(t)")(1.0) == pytest.approx(math.sin(1.0))
    assert parse(2)(5.0) == 2.0


def test_signal_text_round_trips():
    s = parse("14 + 1*sin(0.1*t) - 0.5*cos(0.3*t - 1)")
    assert parse(s.text()) == s
    assert Signal.from_row(s.row()) == s


@pytest.mark.parametrize("text,where", [
    ("3 + ", "expected"), ("__import__('os')", "unexpected character"), ("2*t", "'*' must be followed"),
    ("sin(0.1*x)", "unexpected character"), ("1 + sin(t) + sin(t) + sin(t) + sin(t)", "at most 3"),
    ("", "empty"), ("3 3", "expected '.' or '-'"),
])  # fmt: skip
def test_bad_signal_text_is_rejected_with_a_reason(text, where):
    with pytest.raises(SignalError, match=where):
        parse(text)


def test_paper_scenario_reads_as_errata_say():
    sc = scenario.load("paper")
    assert sc.duration == 180.0 and sc.dt == 0.001 and sc.seed == 1
    assert list(sc.x0[:3]) == [12.0, 1.5, -7.0]  # E24
    assert sc.upper["theta"](0.0) == pytest.approx(math.radians(11.46 - 1.15 * math.cos(0.2)))  # E17
    assert sc.lower["theta"](0.0) == pytest.approx(math.radians(-17.2))
    assert sc.plant.mass == pytest.approx(880.0)  # E22
    assert sc.gains.gamma2 > sc.gains.k_rho1 / (2 * sc.gains.nu2)  # E18


def write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def paper_text():
    return scenario.resolve("paper").read_text()


def test_malformed_scenario_names_file_key_and_problem(tmp_path):
    bad = paper_text().replace('X = "8 + 3*cos', 'X = "8 + 3*cosh', 1)
    path = write(tmp_path, bad)
    with pytest.raises(ScenarioError) as exc:
        scenario.load(path)
    assert path in str(exc.value) and "trajectory.X" in str(exc.value) and "unexpected" in str(exc.value)


@pytest.mark.parametrize("old,new,key", [
    ("duration = 180.0", "duration = -1", "run.duration"),
    ("h12 = 1.78", "h1_2 = 1.78", "controller.h1_2"),
    ("position = [12.0, 1.5, -7.0]", "position = [12.0, 1.5]", "initial.position"),
    ('psi = { lower = "-17.2", upper = "17.2" }', 'psi = { lower = "17.2", upper = "-17.2" }', "bounds.psi"),
    ("gamma2 = ", "gamma2 = 0.5 #", "gamma2"),
    ("[run]", "[rnu]", "[rnu]"),
])  # fmt: skip
def test_invalid_values_are_rejected(tmp_path, old, new, key):
    text = paper_text()
    assert old in text
    with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
        scenario.load(write(tmp_path, text.replace(old, new, 1)))


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scenario.load(write(tmp_path, "[run\n"))
    with pytest.raises(ScenarioError, match="no such scenario"):
        scenario.load("no-such-scenario")
