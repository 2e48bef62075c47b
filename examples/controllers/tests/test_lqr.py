"""The example's own tests: the LQR gains solve the Riccati equation, both forms give the same command,
and it holds the hover scenario in process (fast) and as heli-sitl's processes (the heli fixture)."""

import numpy as np
import pytest
from heli_lqr import LQR, LQR_COMPILED, law

from autopilot import api


@pytest.mark.parametrize(("q", "qd", "r"), [(4.0, 4.0, 1.0), (1e5, 400.0, 1.0), (0.3, 0.0, 7.0)])
def test_the_gains_solve_the_riccati_equation_of_a_double_integrator(q, qd, r):
    kp, kv = law._lqr_gains(q, qd, r)
    a, b = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    # P from K = R^-1 B' P (its second row) and the (1,1) entry of the Riccati equation: p12^2 / r = q
    p12, p22 = r * kp, r * kv
    p11 = p12 * p22 / r  # the (1,2) entry: p11 - p12 p22 / r = 0
    p = np.array([[p11, p12], [p12, p22]])
    residual = a.T @ p + p @ a - p @ b @ b.T @ p / r + np.diag([q, qd])
    assert np.allclose(residual, 0.0, atol=1e-9 * max(q, 1.0))
    assert np.all(np.linalg.eigvals(a - b @ np.array([[kp, kv]])).real < 0)


def test_the_plain_and_the_compiled_form_command_the_same():
    vehicle = api.Vehicle(800.0, 358.4, 777.9, 601.4, 9.8, 40000.0, 20000.0)
    params = {name: p.default for name, p in law.PARAMETERS.items()}
    meas = np.array([1.0, -2.0, -9.0, 0.1, 0.2, -0.1, 0.02, -0.03, 0.1, 0.01, 0.0, -0.02])
    refs = np.zeros(api.REFS_SIZE)
    refs[api.REFS_POS_SAFE : api.REFS_POS_SAFE + 3] = (0.0, 0.0, -10.0)
    plain = LQR(params, vehicle)
    plain.reset()
    cmd_plain = plain.step(api.Frame(0.0, 0.004, meas, refs, True))
    cmd, signals = np.zeros(4), np.zeros(len(law.SIGNALS))
    LQR_COMPILED.step(0.0, 0.004, meas, refs, vehicle.as_array(), LQR_COMPILED.param_array(params), np.zeros(0),
                      True, cmd, signals)  # fmt: skip
    assert np.array_equal(cmd_plain, cmd) and cmd[0] > 0
    assert plain.published["e_x"] == signals[0] == 1.0


@pytest.mark.heli(scenario="hover", controller="lqr_compiled")
def test_lqr_holds_the_hover_in_process(heli_inprocess):
    flight = heli_inprocess.fly(20.0)
    flight.hold_within(between=(10.0, 20.0), Z=(-10.5, -9.5), phi=(-5, 5), theta=(-5, 5))
    assert not flight.metrics["lost"]


@pytest.mark.slow
@pytest.mark.heli(scenario="hover", controller="lqr_compiled", duration=30)
def test_lqr_holds_the_hover_as_processes(heli):
    heli.fly_until(10.0)
    heli.hold_within(5.0, Z=(-10.5, -9.5), phi=(-5, 5), theta=(-5, 5))
    assert not heli.metrics()["lost"]
