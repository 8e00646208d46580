"""Lane-change NMPC on the dynamic bicycle model (paper, Lane-change Control, Table III, Constraints).

Cost over the horizon (paper, eq. J of Lane-change Control)::

    J = sum_{k=1..T} lambda_v (u_k - v_ref)^2 + lambda_y (y_k - y_ref)^2 + lambda_l max(0, d_des,k - d_l,k)
      + sum_{k=0..T-1} lambda_delta delta_k^2 + lambda_a a_k^2
                       + lambda_ddelta (delta_k - delta_{k-1})^2 + lambda_da (a_k - a_{k-1})^2
      + w_v sigma_k                                  (project's choice: softened speed bounds)
      + lambda_r max(0, d_des,r,k - d_r,k)           (project's choice: the target lane's follower)

``d_l,k = leader_pos_k - leader_length - x_k`` (bumper to bumper: the model's ``x`` is the ego's
front-bumper position). The hinge's desired gap is ``d_des,k = d_safe + t_h u_k``: the paper's constant
``d_safe = 3b`` with ``t_h = 0`` (``control=paper``), or the decision's own time-gap policy
``d0 + t_h u_k`` of Table I (``control=time_gap``: ``d_safe = d0``); with ``t_h = 0`` the NLP is the
constant hinge exactly (no speed term is built). ``delta_{-1}, a_{-1}`` are the previously applied input, so the first
Delta terms penalise the change from what the vehicle is doing now (the paper's sums start one step
later; project's choice). The state terms start at k = 1 since X_0 is the measurement. The hinge
``max(0, lambda_l (d_des - d_l))`` is exact via a slack ``s_l >= 0, s_l >= d_des - d_l`` with linear
cost ``lambda_l s_l``. The leader is given per step (a predicted lane envelope, :mod:`controller.loop.lanes`):
a step without one leaves the hinge idle there.

Rear gap (follower-aware lane changes; not in the paper, whose NMPC ignores the target lane's follower;
``lambda_r = 0`` in ``control=paper``): during a lane change the predicted follower of the target lane
(front bumper ``f_k``, speed ``v_f,k``) is kept behind ``d_r,k = x_k - b - f_k >= d_des,r,k =
d_safe_rear + t_h_rear v_f,k`` by the same exact hinge, slack ``s_r``, linear cost ``lambda_r s_r``;
``rear_abort_gap`` is the gap below which the driver gives the change up (:mod:`controller.loop.driver`).

Constraints: ``u in [v_min, v_max]`` softened by ``sigma >= 0`` (``v_min - sigma <= u <= v_max + sigma``,
so a leader slower than v_min never makes the problem infeasible), ``y in [y_min, y_max]`` (the
road, :class:`datagen.road.Road`), ``delta in [delta_min, delta_max]``, ``a in [a_min, a_max]``.

Transcription: multiple shooting with one RK4 step per ``T_s``; the state is augmented with the previous
input (``[X, a_prev, delta_prev]``) so that every term is stage-local, and the hinge and speed slacks
constrain ``x_{k+1} = F(x_k, u_k)`` at stage k. That is the OCP structure the structure-exploiting
interior-point solver **fatrop** detects (``structure_detection: auto``); IPOPT on the same NLP is the
portable alternative. Warm-started from the previous solution shifted by one stage. Optionally the NLP's
functions are generated as C, compiled with the system C compiler once and cached on disk (keyed by a
hash of the generated code); without a compiler the solver runs on CasADi's virtual machine.

How it is solved (``scheme``): ``converged`` solves this NLP to convergence every call; ``rti`` takes one
Gauss-Newton SQP step on the very same NLP from the shifted previous solution (real-time iteration,
:mod:`controller.mpc.rti`, HPIPM on the OCP structure above) and solves to convergence only when that
step's QP fails or leaves a constraint residual above ``rti_max_residual`` (and at the first call).

Faults never raise: a solver error, a non-converged / infeasible solve or a non-finite result returns a
safe keep-lane command (:meth:`LaneChangeController.safe_command`) with ``fallback=True`` and increments
``n_fallbacks``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from enum import IntEnum

import casadi as ca
import numpy as np

from controller.mpc.codegen import compiled_nlp
from controller.mpc.rti import OCPStructure, RealTimeIteration
from controller.mpc.vehicle import N_INPUT, N_STATE, Input, State, VehicleParams, VehicleState, casadi_rk4
from datagen.road import Road

log = logging.getLogger(__name__)

# Stage layout of the NLP's variables, stage-ordered for fatrop: w = [x_0, w_0, x_1, w_1, ..., w_{T-1}, x_T]
#   x_k = [x, y, phi, u, v, omega, a_prev, delta_prev]  augmented state: the bicycle state X_k (State),
#                                                       then the input applied one step before
#   w_k = [a, delta, s_l, sigma, s_r]                   stage controls: the input U_k (Input), then the
#                                                       slacks of the leader hinge, the speed bounds and
#                                                       the rear-gap hinge
NX = N_STATE + N_INPUT  # augmented state
NW = N_INPUT + 3  # stage controls
NG = NX + 4  # per-stage constraints: dynamics (NX), hinge, speed low, speed high, rear hinge
NSTAGE = NX + NW
STATE = slice(0, N_STATE)  # X_k in x_k
PREV_INPUT = slice(N_STATE, NX)  # [a_prev, delta_prev] in x_k
INPUT = slice(0, N_INPUT)  # U_k = [a, delta] in w_k


class Control(IntEnum):
    """Position of each stage control in ``w_k``."""

    a = Input.a  # m/s^2
    delta = Input.delta  # rad
    s_l = 2  # m, leader-distance hinge slack: s_l >= max(0, d_des - d_l)
    sigma = 3  # m/s, speed-bound slack: v_min - sigma <= u <= v_max + sigma
    s_r = 4  # m, rear-gap hinge slack: s_r >= max(0, d_des,r - d_r)


SCHEMES = ("converged", "rti")  # control.scheme: the NLP solved to convergence, or real-time iteration


def _x_at(k: int) -> slice:
    """Where ``x_k`` lies in the stage-ordered variable vector."""
    return slice(k * NSTAGE, k * NSTAGE + NX)


def _w_at(k: int) -> slice:
    """Where ``w_k`` lies in the stage-ordered variable vector."""
    return slice(k * NSTAGE + NX, (k + 1) * NSTAGE)


@dataclass(frozen=True)
class ControlParams:
    """NMPC parameters (conf/control/{paper,time_gap}.yaml; paper Table III, Constraints)."""

    T: int  # steps (project choice, as the decision's Table I horizon)
    T_s: float  # s
    v_ref: float  # m/s, Table I (reference speed, shared with the decision)
    lambda_v: float  # Table III
    lambda_y: float  # Table III
    lambda_delta: float  # Table III
    lambda_ddelta: float  # Table III
    lambda_a: float  # Table III
    lambda_da: float  # Table III
    lambda_l: float  # Table III
    d_safe: float  # m, the hinge's desired gap at standstill (paper: d_safe = 3b; time_gap: Table I's d0)
    t_h: float  # s, the hinge's time gap: d_des = d_safe + t_h u (paper: 0; time_gap: Table I's t_h)
    v_min: float  # m/s, Constraints
    v_max: float  # m/s, Constraints
    delta_min_deg: float  # deg, Constraints
    delta_max_deg: float  # deg, Constraints
    a_min: float  # m/s^2, Constraints
    a_max: float  # m/s^2, Constraints
    w_v_soft: float  # project's choice: speed-slack weight (< lambda_l: the gap wins)
    solver: str  # project's choice: "fatrop" (structure exploiting) or "ipopt"
    max_iter: int  # project's choice: solver iteration cap per call
    tol: float  # project's choice: solver tolerance
    codegen: bool  # project's choice: compile the NLP functions to C (cached on disk)
    codegen_flags: list[str]  # project's choice: C compiler flags
    cache_dir: str  # project's choice: where compiled NLPs are kept
    compiler: str  # project's choice: C compiler used for codegen
    fallback_k_y: float  # rad/m, project's choice: keep-lane law delta = k_y e_y - k_phi phi
    fallback_k_phi: float  # rad/rad, project's choice
    fallback_brake: float  # m/s^2, project's choice: the fallback brakes with max(a_min, -this)
    solver_options: dict  # extra plugin options (e.g. {"fatrop.mu_init": 0.1})
    retry_solver: str | None  # project's choice: second try (cold) when the first solver fails
    scheme: str  # project's choice: "converged" (solve the NLP every step) or "rti" (one SQP iteration)
    rti_qp_solver: str  # project's choice: casadi.conic plugin of the RTI's QP ("hpipm" or "fatrop")
    rti_qp_options: dict  # project's choice: that plugin's own options
    rti_max_residual: float  # project's choice: largest constraint violation an RTI step may leave
    lambda_r: float = 0.0  # project's choice: rear-gap hinge weight (the paper has none: 0)
    d_safe_rear: float = 0.0  # m, the rear hinge's desired gap at standstill
    t_h_rear: float = 0.0  # s, its time gap on the follower's speed: d_des,r = d_safe_rear + t_h_rear v_f
    rear_abort_gap: float | None = None  # m: a change whose predicted rear gap falls below this is given up
    retry_max_iter: int = (
        300  # project's choice: the cold retry's iteration cap (a cold start needs ~100-250)
    )

    def __post_init__(self) -> None:
        if (
            self.T < 2
            or self.T_s <= 0
            or self.v_min >= self.v_max
            or self.a_min >= self.a_max
            or self.d_safe < 0
            or self.t_h < 0
            or self.lambda_r < 0
            or self.d_safe_rear < 0
            or self.t_h_rear < 0
            or self.retry_max_iter < 1
        ):
            raise ValueError(f"control: inconsistent parameters {self}")
        if (
            self.delta_min_deg >= self.delta_max_deg
            or self.solver not in ("fatrop", "ipopt")
            or self.retry_solver not in (None, "fatrop", "ipopt")
        ):
            raise ValueError(f"control: bad steering bounds or solver in {self}")
        if self.scheme not in SCHEMES or self.rti_qp_solver not in ("hpipm", "fatrop"):
            raise ValueError(
                f"control: scheme must be one of {SCHEMES} and rti_qp_solver hpipm or fatrop, "
                f"got {self.scheme!r}, {self.rti_qp_solver!r}"
            )
        if not self.rti_max_residual > 0:
            raise ValueError(f"control: rti_max_residual must be > 0, got {self.rti_max_residual}")

    @property
    def delta_min(self) -> float:
        return math.radians(self.delta_min_deg)

    @property
    def delta_max(self) -> float:
        return math.radians(self.delta_max_deg)


@dataclass(kw_only=True)
class ControlResult:
    """One NMPC call. ``a``, ``delta`` are the input to apply now (within bounds, always finite).

    ``trajectory``: predicted ``(T + 1, 6)`` bicycle states (row 0 = the measurement), ``inputs``:
    ``(T, 2)`` planned ``[a, delta]``, ``leader_gap``: predicted ``d_l`` ``(T + 1,)`` (inf without a
    leader), ``rear_gap``: predicted ``d_r`` to the given follower (inf at steps without one); NaN on a
    fallback. ``status`` is the solver's. ``solve_ms`` is the whole call; with ``scheme=rti`` the input
    is ready ``prepare_ms`` earlier (the feedback latency).
    """

    a: float
    delta: float
    trajectory: np.ndarray
    inputs: np.ndarray
    leader_gap: np.ndarray
    status: str
    solve_ms: float
    fallback: bool
    iterations: int = -1
    cost: float = math.nan
    scheme: str = "converged"  # what produced the input: "rti" (one SQP step) or "converged" (the NLP solve)
    prepare_ms: float = 0.0  # RTI: the part of solve_ms spent preparing the next step (after the input)
    rear_gap: np.ndarray | None = None  # m, predicted d_r to the target lane's follower (inf: none)


def _build_nlp(vp: VehicleParams, p: ControlParams, y_min: float, y_max: float) -> tuple[dict, dict]:
    """The multiple-shooting NLP (stage-ordered for fatrop) and its constant bounds."""
    T = p.T
    F = casadi_rk4(vp, p.T_s)

    # ---- parameters: the target lane's center, the leader's predicted rear bumper, the follower's bound --
    y_ref = ca.SX.sym("y_ref")
    active = ca.SX.sym("leader_active", T + 1)  # per step: 1 with a leader, 0 without (the hinge idle)
    lead = ca.SX.sym("leader_rear", T + 1)  # leader_pos - leader_length at k = 0..T
    rear_on = ca.SX.sym("follower_active", T + 1)  # per step: 1 with a target-lane follower during a change
    rear = ca.SX.sym("rear_bound", T + 1)  # f_k + b + d_des,r,k: the smallest ego x keeping the rear gap
    par = ca.vertcat(y_ref, active, lead, rear_on, rear)

    # ---- variables: augmented states x_0..x_T and stage controls w_0..w_{T-1} ----------------------------
    xs = [ca.SX.sym(f"x_{k}", NX) for k in range(T + 1)]
    ws = [ca.SX.sym(f"w_{k}", NW) for k in range(T)]

    # ---- dynamics: X_{k+1} = F(X_k, U_k), one RK4 step per T_s; U_k becomes x_{k+1}'s previous input -----
    X_next = [F(xs[k][STATE], ws[k][INPUT]) for k in range(T)]
    dynamics = [xs[k + 1] - ca.vertcat(X_next[k], ws[k][INPUT]) for k in range(T)]

    # ---- hinge and soft speed bounds, on the state each stage's input reaches ---------------------------
    path = []
    for k in range(T):
        _, _, s_l, sigma, s_r = ca.vertsplit(ws[k])
        x_next, _, _, u_next, _, _ = ca.vertsplit(X_next[k])
        d_l = lead[k + 1] - x_next  # bumper-to-bumper gap to the leader
        d_des = p.d_safe + p.t_h * u_next if p.t_h else p.d_safe  # the hinge's desired gap d_des,k+1
        path.append(
            ca.vertcat(
                s_l - active[k + 1] * (d_des - d_l),  # s_l >= d_des - d_l (with a leader)
                u_next + sigma,  # v_min <= u + sigma
                u_next - sigma,  # u - sigma <= v_max
                s_r - rear_on[k + 1] * (rear[k + 1] - x_next),  # s_r >= d_des,r - d_r (with a follower)
            )
        )

    # ---- cost (paper, eq. J of Lane-change Control): inputs and their changes per stage, state from k = 1 -
    def tracking(x_k: ca.SX) -> ca.SX:
        _, y, _, u, _, _, _, _ = ca.vertsplit(x_k)
        return p.lambda_v * (u - p.v_ref) ** 2 + p.lambda_y * (y - y_ref) ** 2

    J = 0
    for k in range(T):
        a, delta, s_l, sigma, s_r = ca.vertsplit(ws[k])
        a_prev, delta_prev = ca.vertsplit(xs[k][PREV_INPUT])
        J += (
            p.lambda_delta * delta**2
            + p.lambda_a * a**2
            + p.lambda_ddelta * (delta - delta_prev) ** 2
            + p.lambda_da * (a - a_prev) ** 2
            + p.lambda_l * s_l
            + p.w_v_soft * sigma
            + p.lambda_r * s_r
        )
        if k > 0:
            J += tracking(xs[k])
    J += tracking(xs[T])

    # ---- bounds: a and delta (paper, Constraints), slacks >= 0, the road's edges on y ---------------------
    # x_0 is left free here: each call fixes it to the measurement (LaneChangeController.solve).
    lb_x0, ub_x0 = np.full(NX, -np.inf), np.full(NX, np.inf)
    lb_x, ub_x = np.full(NX, -np.inf), np.full(NX, np.inf)
    lb_x[State.y], ub_x[State.y] = y_min, y_max
    lb_w, ub_w = np.zeros(NW), np.full(NW, np.inf)
    lb_w[Control.a], ub_w[Control.a] = p.a_min, p.a_max
    lb_w[Control.delta], ub_w[Control.delta] = p.delta_min, p.delta_max
    # per stage: dynamics (= 0), then hinge (>= 0), speed low (>= v_min), speed high (<= v_max), rear (>= 0)
    lb_g = np.concatenate([np.zeros(NX), [0.0, p.v_min, -np.inf, 0.0]])
    ub_g = np.concatenate([np.zeros(NX), [np.inf, np.inf, p.v_max, np.inf]])

    # ---- the NLP, stage by stage: w = [x_0, w_0, x_1, ..., x_T], g = [dynamics_k, path_k for each k] -----
    w = [xs[0]] + [v for k in range(T) for v in (ws[k], xs[k + 1])]
    g = [c for k in range(T) for c in (dynamics[k], path[k])]
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
    bounds = {
        "lbx": np.concatenate([lb_x0] + [lb_w, lb_x] * T),
        "ubx": np.concatenate([ub_x0] + [ub_w, ub_x] * T),
        "lbg": np.tile(lb_g, T),
        "ubg": np.tile(ub_g, T),
    }
    return nlp, bounds


def _solver_options(p: ControlParams, equality: list[bool], solver: str, max_iter: int) -> dict:
    if solver == "fatrop":
        opts = {
            "structure_detection": "auto",
            "equality": equality,
            "print_time": False,
            "fatrop.print_level": 0,
            "fatrop.max_iter": max_iter,
            "fatrop.tol": p.tol,
        }
    else:
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.tol": p.tol,
            "ipopt.warm_start_init_point": "yes",
        }
    if solver == p.solver:
        opts.update(p.solver_options)
    return opts


@dataclass(frozen=True)
class NLPSolvers:
    """The NMPC's NLP as CasADi solvers: what building a :class:`LaneChangeController` costs (the NLP, its
    C code generated and hashed for the compile cache, the library loaded: about 1.5 s of CPU)."""

    nlp: dict  # the NLP's CasADi expressions (x, p, f, g; the real-time iteration builds on them)
    bounds: dict  # lbx, ubx, lbg, ubg of the NLP (read only; the solve copies what it changes)
    equality: list[bool]  # which constraint rows are equalities (fatrop's structure)
    solver: ca.Function  # the converged solve (params.solver, on the compiled library where there is one)
    compiled: bool  # whether ``solver`` runs the compiled library
    retry: ca.Function | None  # params.retry_solver on the same NLP, uncompiled (None: no retry)


_SOLVERS: dict[str, NLPSolvers] = {}
"""The solvers this process built, by the problem they solve (:func:`nlp_solvers`): a process that drives
many episodes (an evaluation worker) builds each NMPC once, not once per episode and policy."""


def nlp_solvers(params: ControlParams, vehicle: VehicleParams, y_min: float, y_max: float) -> NLPSolvers:
    """The solvers of the NLP that ``params``, ``vehicle`` and the road's lateral bounds define, built on
    the first call in this process and shared by every controller of the same problem afterwards (a
    CasADi function keeps no state between calls that a later call depends on)."""
    key = repr((params, vehicle, float(y_min), float(y_max)))
    if key not in _SOLVERS:
        nlp, bounds = _build_nlp(vehicle, params, y_min, y_max)
        equality = [bool(lo == hi) for lo, hi in zip(bounds["lbg"], bounds["ubg"], strict=True)]
        opts = _solver_options(params, equality, params.solver, params.max_iter)
        so = (
            compiled_nlp(
                "lanechange_nmpc",
                params.solver,
                nlp,
                opts,
                params.compiler,
                params.codegen_flags,
                params.cache_dir,
            )
            if params.codegen
            else None
        )
        retry = None
        if params.retry_solver is not None and params.retry_solver != params.solver:
            retry = ca.nlpsol(
                f"lanechange_nmpc_retry_{params.retry_solver}",
                params.retry_solver,
                nlp,
                _solver_options(params, equality, params.retry_solver, params.retry_max_iter),
            )
        solver = ca.nlpsol(f"lanechange_nmpc_{params.solver}", params.solver, so if so else nlp, opts)
        _SOLVERS[key] = NLPSolvers(nlp, bounds, equality, solver, so is not None, retry)
    return _SOLVERS[key]


class LaneChangeController:
    """Lane-change NMPC (paper, Lane-change Control). Build once, then call :meth:`solve` each step; the
    NLP's solvers are built once per process for each problem (:func:`nlp_solvers`)."""

    def __init__(self, params: ControlParams, vehicle: VehicleParams, road: Road) -> None:
        self.params = params
        self.vehicle = vehicle
        self.road = road
        self.n_fallbacks = 0
        self.n_solves = 0
        built = nlp_solvers(params, vehicle, road.y_min, road.y_max)
        self._bounds, self._equality = built.bounds, built.equality
        self.compiled = built.compiled
        self.solver = built.solver
        self.solver_name = params.solver + ("+codegen" if self.compiled else "")
        self.retry = built.retry
        self.n_retries = 0
        self.rti: RealTimeIteration | None = None
        if params.scheme == "rti":
            self.rti = RealTimeIteration(
                "lanechange_rti",
                built.nlp,
                OCPStructure(N=params.T, nx=NX, nu=NW, ng=NG - NX),
                params.rti_qp_solver,
                params.rti_qp_options,
                (params.compiler, params.codegen_flags, params.cache_dir) if params.codegen else None,
            )
            self.solver_name = f"rti:{params.rti_qp_solver}" + ("+codegen" if self.rti.compiled else "")
        self.n_rti_steps = 0  # inputs given by an RTI step
        self.n_rti_fallbacks = 0  # RTI steps replaced by the converged solve (QP trouble, residual)
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None

    # ------------------------------------------------------------------ helpers
    def reset(self) -> None:
        """Forget the warm start (e.g. after a teleport)."""
        self._w = self._lam_g = None
        if self.rti is not None:
            self.rti.reset()

    def _initial_guess(self, X0: np.ndarray, U_prev: np.ndarray) -> np.ndarray:
        """Straight ahead in the current lane at the measured speed, the previous input held at stage 0."""
        p, T = self.params, self.params.T
        w = np.zeros(NX + T * NSTAGE)
        for k in range(T + 1):
            xk = np.concatenate([X0, U_prev])
            xk[State.x] = X0[State.x] + X0[State.u] * p.T_s * k
            if k > 0:
                xk[[State.phi, State.v, State.omega]] = 0.0
            w[_x_at(k)] = xk
        w[_w_at(0)][INPUT] = U_prev
        return w

    @staticmethod
    def _shift(v: np.ndarray, block: int, head: int) -> np.ndarray:
        """Shift a stage-ordered vector by one stage, repeating the last stage."""
        out = v.copy()
        out[head:-block] = v[head + block :]
        return out

    def safe_command(self, X0: np.ndarray) -> tuple[float, float]:
        """Keep-lane fallback: steer to the current lane's center, brake moderately; within bounds."""
        p = self.params
        y, phi = float(X0[State.y]), float(X0[State.phi])
        if not (math.isfinite(y) and math.isfinite(phi)):
            return max(p.a_min, -p.fallback_brake), 0.0
        y_c = float(self.road.lane_center(self.road.lane_of(y)))
        delta = p.fallback_k_y * (y_c - y) - p.fallback_k_phi * phi
        return max(p.a_min, -p.fallback_brake), float(np.clip(delta, p.delta_min, p.delta_max))

    @staticmethod
    def _call(solver, args: dict) -> tuple[dict, dict, str]:
        sol = solver(**args)
        stats = solver.stats()
        return sol, stats, str(stats.get("return_status", "unknown"))

    def _converged(
        self, X0: np.ndarray, U_prev: np.ndarray, x0_aug: np.ndarray, par: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, str, int, float]:
        """The NLP solved to convergence (``scheme=converged``, and the RTI's fallback), warm-started from
        the previous solution shifted by one stage; a cold retry with ``retry_solver`` when it fails.
        Returns ``(w, lam_g, status, iterations, cost)``; raises when no solver succeeded."""
        T = self.params.T
        lbx, ubx = self._bounds["lbx"].copy(), self._bounds["ubx"].copy()
        lbx[_x_at(0)] = ubx[_x_at(0)] = x0_aug
        if self._w is None:
            w0 = self._initial_guess(X0, U_prev)
            lam_g0 = np.zeros(T * NG)
        else:
            w0 = self._shift(self._w, NSTAGE, NX)
            w0[_x_at(0)] = x0_aug
            lam_g0 = self._shift(self._lam_g, NG, 0)
        args = dict(
            x0=w0, lam_g0=lam_g0, p=par, lbx=lbx, ubx=ubx, lbg=self._bounds["lbg"], ubg=self._bounds["ubg"]
        )
        sol, stats, status = self._call(self.solver, args)
        if not stats.get("success", False) and self.retry is not None:
            self.n_retries += 1
            log.debug(
                "control: %s returned %s, retrying with %s",
                self.params.solver,
                status,
                self.params.retry_solver,
            )
            args.update(x0=self._initial_guess(X0, U_prev), lam_g0=np.zeros(T * NG))
            args["x0"][_x_at(0)] = x0_aug
            sol, stats, status = self._call(self.retry, args)
        w = np.asarray(sol["x"]).reshape(-1)
        if not stats.get("success", False) or not np.all(np.isfinite(w)):
            raise RuntimeError(f"solver returned {status}")
        lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        return w, lam_g, status, int(stats.get("iter_count", -1)), float(sol["f"])

    def _rti_step(self, x0_aug: np.ndarray, par: np.ndarray) -> tuple[tuple | None, tuple | None]:
        """``scheme=rti``: one SQP step from the prepared (shifted) previous solution. Returns
        ``(step, None)`` with ``step = (w, lam_g, status, qp_iterations, cost)``, or ``(None, rejected)``
        when the caller must solve to convergence instead: nothing prepared yet (``rejected`` None), the QP
        reported trouble or a non-finite step (None), or the step's constraint residual exceeds
        ``rti_max_residual`` (``rejected``: that step, the caller's last resort before the safe command)."""
        assert self.rti is not None
        if not self.rti.prepared:
            return None, None
        b = self._bounds
        try:
            step = self.rti.feedback(x0_aug, par, b["lbx"], b["ubx"], b["lbg"], b["ubg"])
        except Exception as exc:  # noqa: BLE001 - the converged solve takes over
            self.n_rti_fallbacks += 1
            log.debug("control: RTI step failed (%s); solving to convergence", exc)
            return None, None
        out = (step.w, step.lam_g, f"rti ({step.status})", step.qp_iterations, step.cost)
        if step.ok and step.residual <= self.params.rti_max_residual:
            self.n_rti_steps += 1
            return out, None
        self.n_rti_fallbacks += 1
        log.debug(
            "control: RTI step rejected (QP %s, residual %.3g); solving to convergence",
            step.status,
            step.residual,
        )
        return None, (out if step.ok and math.isfinite(step.residual) else None)

    # ------------------------------------------------------------------ main call
    def solve(
        self,
        state: VehicleState | np.ndarray,
        y_ref: float,
        leader_pos: np.ndarray | None = None,
        leader_length: float = 5.0,
        u_prev: tuple[float, float] | np.ndarray = (0.0, 0.0),
        follower_pos: np.ndarray | None = None,
        follower_speed: np.ndarray | None = None,
    ) -> ControlResult:
        """One NMPC step.

        ``state``: the measured bicycle state; ``y_ref``: the target lane's center
        (``road.lane_center(lane)``); ``leader_pos``: predicted front-bumper x of the (target-lane)
        leader, ``(T + 1,)`` at ``T_s`` spacing, index 0 = now, NaN at steps without one, or None;
        ``u_prev``: the input applied at the previous step ``[a, delta]``; ``follower_pos``,
        ``follower_speed``: the target lane's predicted follower during a lane change (front bumper x and
        speed, ``(T + 1,)``, NaN at steps without one, or None), kept behind the rear gap when
        ``lambda_r > 0``. Returns a :class:`ControlResult`; never raises.
        """
        t0 = time.perf_counter()
        p, T = self.params, self.params.T
        X0 = state.to_array() if isinstance(state, VehicleState) else np.asarray(state, float).reshape(-1)
        U_prev = np.asarray(u_prev, dtype=float).reshape(-1)
        self.n_solves += 1
        try:
            if X0.size != N_STATE or not np.all(np.isfinite(X0)) or not np.all(np.isfinite(U_prev)):
                raise ValueError(f"non-finite or malformed state/input {X0}, {U_prev}")
            lead, active = self._per_step(leader_pos, "leader")
            lead = lead - leader_length
            rear, rear_on = self._per_step(follower_pos, "follower")
            rear_front = np.where(rear_on > 0, rear, np.nan)
            if follower_pos is not None:
                if follower_speed is None:
                    v_f = np.gradient(np.asarray(follower_pos, float).reshape(-1)[: T + 1], p.T_s)
                else:
                    v_f = np.asarray(follower_speed, float).reshape(-1)[: T + 1]
                v_f = np.where(rear_on > 0, v_f, 0.0)
                if v_f.size < T + 1 or not np.all(np.isfinite(v_f)):
                    raise ValueError("follower speed must hold T + 1 samples, finite where the follower is")
                d_des_r = p.d_safe_rear + p.t_h_rear * v_f  # the rear hinge's desired gap d_des,r,k
                rear = np.where(rear_on > 0, rear + self.vehicle.b + d_des_r, 0.0)
            rear_on = rear_on * (p.lambda_r > 0)
            x0_aug = np.concatenate([X0, U_prev])
            par = np.concatenate([[y_ref], active, lead, rear_on, rear])
            step, rejected = self._rti_step(x0_aug, par) if self.rti is not None else (None, None)
            scheme = "rti"
            if step is not None:
                w, lam_g, status, iterations, cost = step
            else:
                try:
                    w, lam_g, status, iterations, cost = self._converged(X0, U_prev, x0_aug, par)
                    scheme = "converged"
                except RuntimeError:
                    if rejected is None:
                        raise
                    # the rejected RTI step (its QP solved, the residual too large) beats keep-lane braking
                    w, lam_g, status, iterations, cost = rejected
            stages = w[:-NX].reshape(T, NSTAGE)  # row k: [x_k, w_k]
            traj = np.vstack([stages[:, STATE], w[_x_at(T)][STATE][None, :]])
            inputs = stages[:, NX:][:, INPUT]
            a = float(np.clip(inputs[0, Input.a], p.a_min, p.a_max))
            delta = float(np.clip(inputs[0, Input.delta], p.delta_min, p.delta_max))
            gap = np.where(active > 0, lead - traj[:, State.x], np.inf)
            rear_gap = np.where(
                np.isfinite(rear_front), traj[:, State.x] - self.vehicle.b - rear_front, np.inf
            )
            self._w, self._lam_g = w, lam_g
            prepare_ms = 0.0
            if self.rti is not None:  # preparation of the next step, before its measurement arrives
                t_prep = time.perf_counter()
                w_bar = self._shift(w, NSTAGE, NX)
                w_bar[_x_at(0)] = w[_x_at(1)]  # the state predicted for the next measurement
                self.rti.prepare(w_bar, par)
                prepare_ms = (time.perf_counter() - t_prep) * 1e3
            return ControlResult(
                a=a,
                delta=delta,
                trajectory=traj,
                inputs=inputs,
                leader_gap=gap,
                status=status,
                solve_ms=(time.perf_counter() - t0) * 1e3,
                fallback=False,
                iterations=iterations,
                cost=cost,
                scheme=scheme,
                prepare_ms=prepare_ms,
                rear_gap=rear_gap,
            )
        except Exception as exc:  # noqa: BLE001 - faults must not reach the closed loop
            self.n_fallbacks += 1
            self.reset()
            log.warning("control fallback (%s): keep lane, brake", exc)
            a, delta = self.safe_command(X0 if X0.size == N_STATE else np.full(N_STATE, np.nan))
            nan_traj = np.full((T + 1, N_STATE), np.nan)
            return ControlResult(
                a=a,
                delta=delta,
                trajectory=nan_traj,
                inputs=np.full((T, N_INPUT), np.nan),
                leader_gap=np.full(T + 1, np.nan),
                status=f"fallback: {exc}",
                solve_ms=(time.perf_counter() - t0) * 1e3,
                fallback=True,
                rear_gap=np.full(T + 1, np.nan),
            )

    def _per_step(self, pos: np.ndarray | None, what: str) -> tuple[np.ndarray, np.ndarray]:
        """A per-step prediction ``(T + 1,)`` as the NLP's parameters: the values (0 where NaN) and the
        steps where the vehicle is (1) or not (0, its hinge idle there); all 0 for None."""
        T = self.params.T
        if pos is None:
            return np.zeros(T + 1), np.zeros(T + 1)
        a = np.asarray(pos, dtype=float).reshape(-1)[: T + 1]
        if a.size < T + 1 or np.any(np.isinf(a)):
            raise ValueError(f"{what} prediction must hold T + 1 samples, finite or NaN")
        on = np.isfinite(a)
        return np.where(on, a, 0.0), on.astype(float)
