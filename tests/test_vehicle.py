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
    lateral_rate,
    rk4_min_speed,
    rk4_step,
    rk4_substeps_at,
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


def rk4_gain(z: complex) -> float:
    """|R(z)| of classic RK4 on y' = lambda y, z = h lambda."""
    return abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def lateral_eigenvalues(vp, u):
    """Eigenvalues of the lateral (v, omega) Jacobian of the numeric model at speed u, by differences."""
    X0, U0, eps = np.array([0, 0, 0, u, 0, 0.0]), np.zeros(2), 1e-6
    J = np.empty((2, 2))
    for j, i in enumerate((4, 5)):
        dX = np.zeros(6)
        dX[i] = eps
        J[:, j] = (dynamics(vp, X0 + dX, U0) - dynamics(vp, X0 - dX, U0))[[4, 5]] / (2 * eps)
    return np.linalg.eigvals(J)


@pytest.mark.parametrize("u", [2.0, 5.0, 8.0, 13.0, 20.0, 27.0, 35.0])
def test_lateral_rate_is_the_fastest_lateral_mode(vp, u):
    assert lateral_rate(vp, u) == pytest.approx(np.abs(lateral_eigenvalues(vp, u)).max(), rel=1e-6)


def test_one_nmpc_step_is_unstable_at_low_speed_without_the_floor(vp):
    """The reason for the floor: one 0.1 s RK4 step amplifies the fastest lateral mode at 8 m/s."""
    z = DT * lateral_eigenvalues(vp, 8.0)
    assert max(rk4_gain(zi) for zi in z) > 1.0
    u_min = rk4_min_speed(vp, DT)
    assert 10.0 < u_min < 20.0
    for u in np.linspace(u_min, 40.0, 30):  # from the floor up, every step is within the bound
        assert DT * lateral_rate(vp, u) <= vp.rk4_max_h_lambda + 1e-9
    assert DT * lateral_rate(vp, u_min - 0.1) > vp.rk4_max_h_lambda


def test_nmpc_step_stays_bounded_at_low_speed(vp):
    """casadi_rk4 with one step per 0.1 s: a lateral disturbance at 6 m/s decays instead of blowing up."""
    F = casadi_rk4(vp, DT)
    X = np.array([0, 0, 0, 6.0, 0.5, 0.2])
    for _ in range(50):
        X = np.asarray(F(X, [0.0, 0.0])).ravel()
    assert np.all(np.isfinite(X)) and abs(X[4]) < 0.05 and abs(X[5]) < 0.05


def test_plant_adds_substeps_at_low_speed(vp):
    assert rk4_substeps_at(vp, 25.0, DT) == vp.rk4_substeps  # unchanged at highway speed
    assert rk4_substeps_at(vp, 3.0, DT) > vp.rk4_substeps
    # a steered car at 4 m/s: lateral speed and yaw rate settle (with 2 fixed sub-steps they diverge)
    X0, U = np.array([0, 0, 0, 4.0, 0.0, 0.0]), np.array([0.0, 0.05])
    X, Xfixed = X0.copy(), X0.copy()
    for _ in range(30):
        X = rk4_step(vp, X, U, DT)
        Xfixed = rk4_step(vp, Xfixed, U, DT, n_sub=vp.rk4_substeps)
    assert abs(X[5] - vp.yaw_rate_gain(4.0) * 0.05) < 0.02 * abs(vp.yaw_rate_gain(4.0) * 0.05) + 1e-3
    assert not (np.all(np.isfinite(Xfixed)) and abs(Xfixed[5]) < 1.0)
