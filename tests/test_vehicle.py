"""Dynamic bicycle model (paper, Dynamic Bicycle Model, Table II)."""

import math

import numpy as np
import pytest
from conftest import evaluate_params

from controller.mpc.vehicle import (
    VehicleParams,
    VehicleState,
    casadi_dynamics,
    casadi_rk4,
    dynamics,
    rk4_step,
)

DT = 0.1


@pytest.fixture(scope="module")
def vp() -> VehicleParams:
    return evaluate_params("vehicle")


def simulate(vp, X, U, n, feedback=None):
    X = np.asarray(X, float)
    for _ in range(n):
        u = U if feedback is None else feedback(X)
        X = rk4_step(vp, X, u, DT)
    return X


def test_config_is_table_ii(vp):
    assert (vp.m, vp.k_f, vp.k_r, vp.l_f, vp.l_r, vp.I_z, vp.b) == (1470, -1e5, -1e5, 1.085, 2.503, 2400, 5)


def test_state_roundtrip():
    s = VehicleState(1.0, -4.8, 0.01, 25.0, 0.1, 0.02)
    assert VehicleState.from_array(s.to_array()) == s


def test_straight_running_keeps_lane(vp):
    X = simulate(vp, [0, -4.8, 0, 25, 0, 0], [0.0, 0.0], 50)
    assert X[1] == pytest.approx(-4.8, abs=1e-12)
    assert X[2] == pytest.approx(0.0, abs=1e-12)
    assert X[0] == pytest.approx(125.0)


def test_step_steer_turns_left(vp):
    X = simulate(vp, [0, -4.8, 0, 25, 0, 0], [0.0, math.radians(1.0)], 10)
    assert X[1] > -4.8 and X[2] > 0 and X[5] > 0


def test_steady_state_yaw_rate_gain(vp):
    """omega / delta = u / (L + K u^2), K = m/L (l_r/C_f - l_f/C_r), C = -k (paper's k < 0)."""
    u0, delta = 25.0, math.radians(0.5)
    # hold u constant: a = -v omega cancels the u' = a + v omega coupling
    X = simulate(vp, [0, 0, 0, u0, 0, 0], None, 60, feedback=lambda X: [-X[4] * X[5], delta])
    assert X[3] == pytest.approx(u0, rel=1e-6)
    assert vp.understeer_gradient > 0  # the Table II car understeers
    assert X[5] / delta == pytest.approx(vp.yaw_rate_gain(u0), rel=1e-3)


def test_casadi_and_numpy_agree(vp):
    rng = np.random.default_rng(0)
    f = casadi_dynamics(vp)
    F = casadi_rk4(vp, DT, vp.rk4_substeps)
    for _ in range(20):
        X = np.array(
            [
                rng.uniform(0, 100),
                rng.uniform(-9, 0),
                rng.uniform(-0.1, 0.1),
                rng.uniform(15, 32),
                rng.uniform(-1, 1),
                rng.uniform(-0.3, 0.3),
            ]
        )
        U = np.array([rng.uniform(-4.5, 2.6), rng.uniform(-0.087, 0.087)])
        np.testing.assert_allclose(np.asarray(f(X, U)).ravel(), dynamics(vp, X, U), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(F(X, U)).ravel(), rk4_step(vp, X, U, DT), rtol=1e-12, atol=1e-10
        )


def test_low_speed_is_guarded(vp):
    X = rk4_step(vp, np.array([0, 0, 0, 0.0, 0.1, 0.1]), np.array([1.0, 0.05]), DT)
    assert np.all(np.isfinite(X))
