"""Dynamic bicycle model of the ego vehicle (paper, Dynamic Bicycle Model, eq. X' = f(X, U), Table II).

State ``X = [x, y, phi, u, v, omega]`` with ``u`` the longitudinal and ``v`` the lateral speed (the
paper's equations; its prose swaps the two names). Input ``U = [a, delta]``. With the
small-angle simplification ``cos delta = 1, sin delta = 0``::

    x'     = u cos phi - v sin phi
    y'     = v cos phi + u sin phi
    phi'   = omega
    u'     = a + v omega
    v'     = -u omega + (F_Y1 + F_Y2) / m
    omega' = (l_f F_Y1 - l_r F_Y2) / I_z
    F_Y1 = k_f ((v + l_f omega) / u - delta),   F_Y2 = k_r (v - l_r omega) / u

The paper's cornering stiffnesses are negative (``k_f = k_r = -1e5 N/rad``): with its slip-angle sign
a positive steer ``delta`` gives a positive (leftward) front force, so ``delta > 0`` turns left.

Two implementations of the same ``f``: :func:`casadi_dynamics` / :func:`casadi_rk4` (symbolic, for the
NMPC) and :func:`rk4_step` (plain floats, for the closed-loop plant). Both guard the division by ``u``
with ``max(u, u_eps)``; the NMPC's also with the floor below.

The lateral modes (v, omega) stiffen as the speed drops: the fastest decays at a rate of about
340 / u per second at low speed with Table II's values (:func:`lateral_rate`), and classic RK4 is
unstable once ``h |lambda|`` passes 2.785 (0.1 s steps below about 11 m/s, 0.05 s below about 6 m/s).
The plant adds sub-steps where the speed needs them, keeping ``h |lambda| <= rk4_max_h_lambda``
(:func:`rk4_substeps_at`; two from 8 m/s up, as before). The NMPC's one step per ``T_s`` cannot, so its
tyre slip angles divide by no less than the speed from which that step keeps the bound
(:func:`rk4_min_speed`, 13.6 m/s for 0.1 s). Below that speed the NMPC's lateral model is not the car's
(its modes slower, its steady yaw-rate gain larger: 3.3 against 1.9 1/s per rad at 7.5 m/s) but stable
(``h |lambda|`` at most 2.5, the ``-u omega`` term keeping the true speed), and the feedback corrects the
difference; unfloored it diverges.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import astuple, dataclass
from enum import IntEnum

import casadi as ca
import numpy as np


class State(IntEnum):
    """Position of each bicycle state in ``X = [x, y, phi, u, v, omega]``."""

    x = 0  # m, longitudinal position (the front bumper's)
    y = 1  # m, lateral position (left positive)
    phi = 2  # rad, yaw angle
    u = 3  # m/s, longitudinal speed
    v = 4  # m/s, lateral speed
    omega = 5  # rad/s, yaw rate


class Input(IntEnum):
    """Position of each input in ``U = [a, delta]``."""

    a = 0  # m/s^2, longitudinal acceleration
    delta = 1  # rad, front steering angle


N_STATE = len(State)
N_INPUT = len(Input)
RK4_STABILITY_LIMIT = 2.785
"""|h lambda| at which classic RK4 stops being stable on the negative real axis."""


@dataclass(frozen=True)
class VehicleParams:
    """Ego vehicle parameters (conf/controller/vehicle.yaml; paper Table II and Lane-change Decision)."""

    m: float  # kg, Table II
    k_f: float  # N/rad, Table II (front axle equivalent sideslip stiffness)
    k_r: float  # N/rad, Table II (rear)
    l_f: float  # m, Table II (C.m. to front axle)
    l_r: float  # m, Table II (C.m. to rear axle)
    I_z: float  # kg m^2, Table II
    b: float  # m, ego body length (paper, Lane-change Decision, Constraints)
    u_eps: float  # m/s, project's choice: the tyre model divides by max(u, u_eps)
    rk4_substeps: int  # project's choice: RK4 sub-steps per plant step in rk4_step (at least)
    rk4_max_h_lambda: float = 2.0  # project's choice: largest h |lambda| of an RK4 step (stable to 2.785)

    def __post_init__(self) -> None:
        if self.m <= 0 or self.I_z <= 0 or self.l_f <= 0 or self.l_r <= 0 or self.b <= 0:
            raise ValueError(f"vehicle: m, I_z, l_f, l_r, b must be positive, got {self}")
        if self.u_eps <= 0 or self.rk4_substeps < 1 or not 0 < self.rk4_max_h_lambda < RK4_STABILITY_LIMIT:
            raise ValueError(
                f"vehicle: need u_eps > 0, rk4_substeps >= 1 and 0 < rk4_max_h_lambda < {RK4_STABILITY_LIMIT},"
                f" got {self}"
            )

    @property
    def wheelbase(self) -> float:
        """L = l_f + l_r."""
        return self.l_f + self.l_r

    @property
    def understeer_gradient(self) -> float:
        """Linear bicycle understeer gradient K [rad / (m/s^2)].

        With positive cornering stiffnesses ``C_f = -k_f``, ``C_r = -k_r`` (the paper's are negative),
        ``K = m / L * (l_r / C_f - l_f / C_r)`` and the steady-state yaw-rate gain is
        ``omega / delta = u / (L + K u^2)``.
        """
        c_f, c_r = -self.k_f, -self.k_r
        return self.m / self.wheelbase * (self.l_r / c_f - self.l_f / c_r)

    def yaw_rate_gain(self, u: float) -> float:
        """Steady-state ``omega / delta`` of the linear bicycle at longitudinal speed ``u``."""
        return u / (self.wheelbase + self.understeer_gradient * u * u)


@dataclass
class VehicleState:
    """Bicycle state ``X = [x, y, phi, u, v, omega]`` in SI units.

    ``x`` is used as the ego's front-bumper longitudinal position (in the recorder's coordinates, docs/data.md,
    a vehicle's position is its front bumper's); for highway yaw angles the front bumper and the C.m.
    differ by a constant offset that the dynamics do not see, so gaps stay bumper to bumper.
    """

    x: float = 0.0
    y: float = 0.0
    phi: float = 0.0
    u: float = 0.0
    v: float = 0.0
    omega: float = 0.0

    def to_array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=float)

    @classmethod
    def from_array(cls, X: np.ndarray | list[float]) -> VehicleState:
        X = np.asarray(X, dtype=float).reshape(-1)
        if X.size != N_STATE:
            raise ValueError(f"VehicleState needs {N_STATE} values, got {X.size}")
        return cls(*(float(v) for v in X))


def casadi_dynamics(params: VehicleParams, u_slip_min: float = 0.0) -> ca.Function:
    """``f(X, U) -> X'`` as a CasADi SX function (paper, eq. of the dynamic bicycle model); the tyre
    slip angles divide by ``max(u, u_eps, u_slip_min)``."""
    X = ca.SX.sym("X", N_STATE)
    U = ca.SX.sym("U", N_INPUT)
    _, _, phi, u, v, omega = ca.vertsplit(X)
    a, delta = U[0], U[1]
    us = ca.fmax(u, max(params.u_eps, u_slip_min))
    f_y1 = params.k_f * ((v + params.l_f * omega) / us - delta)
    f_y2 = params.k_r * (v - params.l_r * omega) / us
    xdot = ca.vertcat(
        u * ca.cos(phi) - v * ca.sin(phi),
        v * ca.cos(phi) + u * ca.sin(phi),
        omega,
        a + v * omega,
        -u * omega + (f_y1 + f_y2) / params.m,
        (params.l_f * f_y1 - params.l_r * f_y2) / params.I_z,
    )
    return ca.Function("bicycle_f", [X, U], [xdot], ["X", "U"], ["Xdot"])


def lateral_rate(params: VehicleParams, u: float) -> float:
    """|lambda| of the fastest lateral mode (1/s): the larger eigenvalue magnitude of the linearised
    (v, omega) dynamics at longitudinal speed ``u`` (slip angles at ``max(u, u_eps)``)."""
    p, us = params, max(u, params.u_eps)
    a11 = (p.k_f + p.k_r) / (p.m * us)
    a12 = (p.l_f * p.k_f - p.l_r * p.k_r) / (p.m * us) - u
    a21 = (p.l_f * p.k_f - p.l_r * p.k_r) / (p.I_z * us)
    a22 = (p.l_f**2 * p.k_f + p.l_r**2 * p.k_r) / (p.I_z * us)
    half_trace, det = (a11 + a22) / 2, a11 * a22 - a12 * a21
    root = cmath.sqrt(half_trace**2 - det)
    return max(abs(half_trace + root), abs(half_trace - root))


def rk4_substeps_at(params: VehicleParams, u: float, dt: float) -> int:
    """RK4 sub-steps for a plant step of ``dt`` at speed ``u``: ``rk4_substeps``, more where the fastest
    lateral mode needs them to keep ``h |lambda| <= rk4_max_h_lambda``."""
    return max(params.rk4_substeps, math.ceil(dt * lateral_rate(params, u) / params.rk4_max_h_lambda))


def rk4_min_speed(params: VehicleParams, h: float, u_max: float = 100.0, tol: float = 1e-3) -> float:
    """The lowest speed (m/s) from which an RK4 step of ``h`` keeps ``h |lambda| <= rk4_max_h_lambda``
    on the lateral modes (``u_eps`` where every speed does); found by bisection, ``tol`` m/s."""
    ok = lambda u: h * lateral_rate(params, u) <= params.rk4_max_h_lambda  # noqa: E731
    lo, hi = params.u_eps, u_max
    if ok(lo):
        return lo
    if not ok(hi):
        raise ValueError(f"vehicle: an RK4 step of {h} s is too long for the lateral modes at any speed")
    while hi - lo > tol:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def casadi_rk4(params: VehicleParams, dt: float, n_sub: int = 1) -> ca.Function:
    """One RK4 step of length ``dt`` (``n_sub`` sub-steps) as a CasADi SX function ``F(X, U) -> X+``;
    the slip angles at no less than :func:`rk4_min_speed` of the sub-step, so the step stays stable."""
    h = dt / n_sub
    f = casadi_dynamics(params, rk4_min_speed(params, h))
    X = ca.SX.sym("X", N_STATE)
    U = ca.SX.sym("U", N_INPUT)
    Xk = X
    for _ in range(n_sub):
        k1 = f(Xk, U)
        k2 = f(Xk + h / 2 * k1, U)
        k3 = f(Xk + h / 2 * k2, U)
        k4 = f(Xk + h * k3, U)
        Xk = Xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("bicycle_rk4", [X, U], [Xk], ["X", "U"], ["Xnext"])


def _f(p: VehicleParams, X: tuple[float, ...], a: float, delta: float) -> tuple[float, ...]:
    _, _, phi, u, v, omega = X
    us = u if u > p.u_eps else p.u_eps
    f_y1 = p.k_f * ((v + p.l_f * omega) / us - delta)
    f_y2 = p.k_r * (v - p.l_r * omega) / us
    c, s = math.cos(phi), math.sin(phi)
    return (
        u * c - v * s,
        v * c + u * s,
        omega,
        a + v * omega,
        -u * omega + (f_y1 + f_y2) / p.m,
        (p.l_f * f_y1 - p.l_r * f_y2) / p.I_z,
    )


def dynamics(params: VehicleParams, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Numeric ``f(X, U)`` (same equations as :func:`casadi_dynamics`)."""
    return np.array(_f(params, tuple(float(v) for v in X), float(U[0]), float(U[1])))


def rk4_step(
    params: VehicleParams, X: np.ndarray, U: np.ndarray, dt: float, n_sub: int | None = None
) -> np.ndarray:
    """Advance the plant by ``dt`` with classic RK4 (:func:`rk4_substeps_at` sub-steps by default:
    ``rk4_substeps``, more at low speed).

    Plain-float arithmetic (no numpy per stage): about 10 us per step. Returns the new state array.
    """
    n = rk4_substeps_at(params, float(X[State.u]), dt) if n_sub is None else n_sub
    h = dt / n
    a, delta = float(U[0]), float(U[1])
    x = tuple(float(v) for v in X)
    for _ in range(n):
        k1 = _f(params, x, a, delta)
        k2 = _f(params, tuple(xi + h / 2 * ki for xi, ki in zip(x, k1, strict=True)), a, delta)
        k3 = _f(params, tuple(xi + h / 2 * ki for xi, ki in zip(x, k2, strict=True)), a, delta)
        k4 = _f(params, tuple(xi + h * ki for xi, ki in zip(x, k3, strict=True)), a, delta)
        x = tuple(
            xi + h / 6 * (q1 + 2 * q2 + 2 * q3 + q4)
            for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4, strict=True)
        )
    return np.array(x)


class BicyclePlant:
    """The closed loop's plant: the bicycle model advanced by :func:`rk4_step`, ``dt`` per :meth:`step`.

    Built once, :meth:`reset` to the measured state, then one :meth:`step` per applied input; ``X`` is
    the current state.
    """

    def __init__(self, params: VehicleParams, dt: float) -> None:
        self.params = params
        self.dt = dt
        self.X = np.zeros(N_STATE)

    def reset(self, X0: np.ndarray) -> None:
        self.X = np.asarray(X0, dtype=float).copy()

    def step(self, U: np.ndarray) -> np.ndarray:
        """Apply ``U = [a, delta]`` for ``dt``; returns the new state."""
        self.X = rk4_step(self.params, self.X, U, self.dt)
        return self.X
