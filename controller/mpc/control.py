"""Lane-change NMPC on the dynamic bicycle model (paper, Lane-change Control, Table III, Constraints).

Cost over the horizon (paper, eq. J of Lane-change Control)::

    J = sum_{k=1..T} lambda_v (u_k - v_ref)^2 + lambda_y (y_k - y_ref)^2 + lambda_l max(0, d_safe - d_l,k)
      + sum_{k=0..T-1} lambda_delta delta_k^2 + lambda_a a_k^2
                       + lambda_ddelta (delta_k - delta_{k-1})^2 + lambda_da (a_k - a_{k-1})^2
      + w_v sigma_k                                  (project's choice: softened speed bounds)

``d_l,k = leader_pos_k - leader_length - x_k`` (bumper to bumper, SPEC "Coordinates": the model's ``x`` is
the ego's front-bumper position). ``delta_{-1}, a_{-1}`` are the previously applied input, so the first
Delta terms penalise the change from what the vehicle is doing now (the paper's sums start one step
later; SPEC/issue choice). The state terms start at k = 1 since X_0 is the measurement. The hinge
``max(0, lambda_l (d_safe - d_l))`` is exact via a slack ``s_l >= 0, s_l >= d_safe - d_l`` with linear
cost ``lambda_l s_l``.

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

Faults never raise: a solver error, a non-converged / infeasible solve or a non-finite result returns a
safe keep-lane command (:meth:`LaneChangeController.safe_command`) with ``fallback=True`` and increments
``n_fallbacks``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from controller.mpc.codegen import compiled_nlp
from controller.mpc.vehicle import N_INPUT, N_STATE, VehicleParams, VehicleState, casadi_rk4
from datagen.road import Road

log = logging.getLogger(__name__)

NX = N_STATE + N_INPUT     # augmented state [X, a_prev, delta_prev]
NW = N_INPUT + 2           # stage controls [a, delta, s_l, sigma]
NG = NX + 3                # per-stage constraints: dynamics, hinge, speed low, speed high
NSTAGE = NX + NW


@dataclass(frozen=True)
class ControlParams:
    """NMPC parameters (conf/controller/control.yaml; paper Table III, Constraints)."""

    T: int = 50                   # steps (project choice, as the decision's Table I horizon)
    T_s: float = 0.1              # s
    v_ref: float = 27.0           # m/s, Table I (reference speed, shared with the decision)
    lambda_v: float = 1.0         # Table III
    lambda_y: float = 100.0       # Table III
    lambda_delta: float = 1e5     # Table III
    lambda_ddelta: float = 1e4    # Table III
    lambda_a: float = 1.0         # Table III
    lambda_da: float = 50.0       # Table III
    lambda_l: float = 500.0       # Table III
    d_safe: float = 15.0          # m, paper: d_safe = 3b
    v_min: float = 20.0           # m/s, Constraints
    v_max: float = 30.0           # m/s, Constraints
    delta_min_deg: float = -5.0   # deg, Constraints
    delta_max_deg: float = 5.0    # deg, Constraints
    a_min: float = -4.5           # m/s^2, Constraints
    a_max: float = 2.6            # m/s^2, Constraints
    w_v_soft: float = 100.0       # project's choice: linear weight of the speed slack (< lambda_l: the gap wins)
    solver: str = "fatrop"        # project's choice: "fatrop" (structure exploiting) or "ipopt"
    max_iter: int = 50            # project's choice: solver iteration cap per call
    tol: float = 1e-6             # project's choice: solver tolerance
    codegen: bool = True          # project's choice: compile the NLP functions to C (cached on disk)
    codegen_flags: tuple[str, ...] = ("-O1",)   # project's choice: C compiler flags
    cache_dir: str = "~/.cache/lanechange-mpc"  # project's choice: where compiled NLPs are kept
    compiler: str = "gcc"         # project's choice: C compiler used for codegen
    fallback_k_y: float = 0.05    # rad/m, project's choice: keep-lane law delta = k_y e_y - k_phi phi
    fallback_k_phi: float = 1.0   # rad/rad, project's choice
    fallback_brake: float = 2.0   # m/s^2, project's choice: the fallback brakes with max(a_min, -this)
    solver_options: dict = field(default_factory=dict)  # extra plugin options (e.g. {"fatrop.mu_init": 0.1})
    retry_solver: str | None = "ipopt"  # project's choice: second try (cold) when the first solver fails

    def __post_init__(self) -> None:
        if self.T < 2 or self.T_s <= 0 or self.v_min >= self.v_max or self.a_min >= self.a_max:
            raise ValueError(f"control: inconsistent parameters {self}")
        if self.delta_min_deg >= self.delta_max_deg or self.solver not in ("fatrop", "ipopt") \
                or self.retry_solver not in (None, "fatrop", "ipopt"):
            raise ValueError(f"control: bad steering bounds or solver in {self}")

    @property
    def delta_min(self) -> float:
        return math.radians(self.delta_min_deg)

    @property
    def delta_max(self) -> float:
        return math.radians(self.delta_max_deg)


@dataclass
class ControlResult:
    """One NMPC call. ``a``, ``delta`` are the input to apply now (within bounds, always finite).

    ``trajectory``: predicted ``(T + 1, 6)`` bicycle states (row 0 = the measurement), ``inputs``:
    ``(T, 2)`` planned ``[a, delta]``, ``leader_gap``: predicted ``d_l`` ``(T + 1,)`` (inf without a
    leader); NaN on a fallback. ``status`` is the solver's.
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


def _build_nlp(vp: VehicleParams, p: ControlParams, y_min: float, y_max: float) -> tuple[dict, dict]:
    """The multiple-shooting NLP (stage-ordered for fatrop) and its constant bounds."""
    T = p.T
    F = casadi_rk4(vp, p.T_s)
    y_ref = ca.SX.sym("y_ref")
    lead = ca.SX.sym("leader_rear", T + 1)   # leader_pos - leader_length
    active = ca.SX.sym("leader_active")
    par = ca.vertcat(y_ref, active, lead)
    w, g, lbw, ubw, lbg, ubg = [], [], [], [], [], []
    J = 0
    xk = ca.SX.sym("x_0", NX)
    w.append(xk)
    lbw += [-np.inf] * NX
    ubw += [np.inf] * NX
    for k in range(T):
        wk = ca.SX.sym(f"w_{k}", NW)
        w.append(wk)
        lbw += [p.a_min, p.delta_min, 0.0, 0.0]
        ubw += [p.a_max, p.delta_max, np.inf, np.inf]
        a, delta, s_l, sigma = wk[0], wk[1], wk[2], wk[3]
        a_prev, delta_prev = xk[N_STATE], xk[N_STATE + 1]
        J += (p.lambda_delta * delta ** 2 + p.lambda_a * a ** 2
              + p.lambda_ddelta * (delta - delta_prev) ** 2 + p.lambda_da * (a - a_prev) ** 2
              + p.lambda_l * s_l + p.w_v_soft * sigma)
        if k > 0:
            J += p.lambda_v * (xk[3] - p.v_ref) ** 2 + p.lambda_y * (xk[1] - y_ref) ** 2
        x_next = F(xk[:N_STATE], wk[:N_INPUT])
        xk1 = ca.SX.sym(f"x_{k + 1}", NX)
        w.append(xk1)
        lbw += [-np.inf, y_min] + [-np.inf] * (NX - 2)
        ubw += [np.inf, y_max] + [np.inf] * (NX - 2)
        # gap-closing constraint first (fatrop's stage layout), then the stage's path constraints
        g.append(xk1 - ca.vertcat(x_next, wk[:N_INPUT]))
        lbg += [0.0] * NX
        ubg += [0.0] * NX
        d_l = lead[k + 1] - x_next[0]
        g.append(ca.vertcat(s_l - active * (p.d_safe - d_l), x_next[3] + sigma, x_next[3] - sigma))
        lbg += [0.0, p.v_min, -np.inf]
        ubg += [np.inf, np.inf, p.v_max]
        xk = xk1
    J += p.lambda_v * (xk[3] - p.v_ref) ** 2 + p.lambda_y * (xk[1] - y_ref) ** 2
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
    bounds = {"lbx": np.array(lbw), "ubx": np.array(ubw), "lbg": np.array(lbg), "ubg": np.array(ubg)}
    return nlp, bounds


def _solver_options(p: ControlParams, equality: list[bool], solver: str) -> dict:
    if solver == "fatrop":
        opts = {"structure_detection": "auto", "equality": equality, "print_time": False,
                "fatrop.print_level": 0, "fatrop.max_iter": p.max_iter, "fatrop.tol": p.tol}
    else:
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": p.max_iter, "ipopt.tol": p.tol, "ipopt.warm_start_init_point": "yes"}
    if solver == p.solver:
        opts.update(p.solver_options)
    return opts


class LaneChangeController:
    """Lane-change NMPC (paper, Lane-change Control). Build once, then call :meth:`solve` each step."""

    def __init__(self, params: ControlParams, vehicle: VehicleParams, road: Road) -> None:
        self.params = params
        self.vehicle = vehicle
        self.road = road
        self.n_fallbacks = 0
        self.n_solves = 0
        nlp, self._bounds = _build_nlp(vehicle, params, road.y_min, road.y_max)
        self._equality = [bool(lo == hi) for lo, hi in zip(self._bounds["lbg"], self._bounds["ubg"])]
        opts = _solver_options(params, self._equality, params.solver)
        name = f"lanechange_nmpc_{params.solver}"
        so = (compiled_nlp("lanechange_nmpc", params.solver, nlp, opts, params.compiler, params.codegen_flags,
                           params.cache_dir) if params.codegen else None)
        self.compiled = so is not None
        self.solver = ca.nlpsol(name, params.solver, so if so else nlp, opts)
        self.solver_name = params.solver + ("+codegen" if self.compiled else "")
        self.retry = None
        if params.retry_solver is not None and params.retry_solver != params.solver:
            self.retry = ca.nlpsol(f"lanechange_nmpc_retry_{params.retry_solver}", params.retry_solver, nlp,
                                   _solver_options(params, self._equality, params.retry_solver))
        self.n_retries = 0
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._last: ControlResult | None = None

    # ------------------------------------------------------------------ helpers
    def reset(self) -> None:
        """Forget the warm start (e.g. after a teleport)."""
        self._w = self._lam_g = None

    def _initial_guess(self, X0: np.ndarray, U_prev: np.ndarray) -> np.ndarray:
        p, T = self.params, self.params.T
        w = np.zeros(NX + T * NSTAGE)
        x = np.concatenate([X0, U_prev])
        for k in range(T + 1):
            xk = x.copy()
            xk[0] = X0[0] + X0[3] * p.T_s * k
            xk[1:3] = X0[1:3] if k == 0 else (X0[1], 0.0)
            xk[4:6] = X0[4:6] if k == 0 else 0.0
            w[k * NSTAGE:k * NSTAGE + NX] = xk
            if k < T:
                w[k * NSTAGE + NX:k * NSTAGE + NX + N_INPUT] = U_prev if k == 0 else 0.0
        return w

    @staticmethod
    def _shift(v: np.ndarray, block: int, head: int) -> np.ndarray:
        """Shift a stage-ordered vector by one stage, repeating the last stage."""
        out = v.copy()
        out[head:-block] = v[head + block:]
        return out

    def safe_command(self, X0: np.ndarray) -> tuple[float, float]:
        """Keep-lane fallback: steer to the current lane's center, brake moderately; within bounds."""
        p = self.params
        y, phi = float(X0[1]), float(X0[2])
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

    # ------------------------------------------------------------------ main call
    def solve(self, state: VehicleState | np.ndarray, y_ref: float,
              leader_pos: np.ndarray | None = None, leader_length: float = 5.0,
              u_prev: tuple[float, float] | np.ndarray = (0.0, 0.0)) -> ControlResult:
        """One NMPC step.

        ``state``: the measured bicycle state; ``y_ref``: the target lane's center
        (``road.lane_center(lane)``); ``leader_pos``: predicted front-bumper x of the (target-lane)
        leader, ``(T + 1,)`` at ``T_s`` spacing, index 0 = now, or None; ``u_prev``: the input applied at
        the previous step ``[a, delta]``. Returns a :class:`ControlResult`; never raises.
        """
        t0 = time.perf_counter()
        p, T = self.params, self.params.T
        X0 = state.to_array() if isinstance(state, VehicleState) else np.asarray(state, float).reshape(-1)
        U_prev = np.asarray(u_prev, dtype=float).reshape(-1)
        self.n_solves += 1
        try:
            if X0.size != N_STATE or not np.all(np.isfinite(X0)) or not np.all(np.isfinite(U_prev)):
                raise ValueError(f"non-finite or malformed state/input {X0}, {U_prev}")
            if leader_pos is None:
                lead = np.zeros(T + 1)
                active = 0.0
            else:
                lead = np.asarray(leader_pos, dtype=float).reshape(-1)[: T + 1] - leader_length
                if lead.size < T + 1 or not np.all(np.isfinite(lead)):
                    raise ValueError("leader prediction must hold T + 1 finite samples")
                active = 1.0
            x0_aug = np.concatenate([X0, U_prev])
            lbx, ubx = self._bounds["lbx"].copy(), self._bounds["ubx"].copy()
            lbx[:NX] = ubx[:NX] = x0_aug
            if self._w is None:
                w0 = self._initial_guess(X0, U_prev)
                lam_g0 = np.zeros(T * NG)
            else:
                w0 = self._shift(self._w, NSTAGE, NX)
                w0[:NX] = x0_aug
                lam_g0 = self._shift(self._lam_g, NG, 0)
            args = dict(x0=w0, lam_g0=lam_g0, p=np.concatenate([[y_ref, active], lead]),
                        lbx=lbx, ubx=ubx, lbg=self._bounds["lbg"], ubg=self._bounds["ubg"])
            sol, stats, status = self._call(self.solver, args)
            if not stats.get("success", False) and self.retry is not None:
                self.n_retries += 1
                log.debug("control: %s returned %s, retrying with %s", self.params.solver, status,
                         self.params.retry_solver)
                args.update(x0=self._initial_guess(X0, U_prev), lam_g0=np.zeros(T * NG))
                args["x0"][:NX] = x0_aug
                sol, stats, status = self._call(self.retry, args)
            w = np.asarray(sol["x"]).reshape(-1)
            if not stats.get("success", False) or not np.all(np.isfinite(w)):
                raise RuntimeError(f"solver returned {status}")
            stages = w[:-NX].reshape(T, NSTAGE)
            traj = np.vstack([stages[:, :N_STATE], w[-NX:][None, :N_STATE]])
            inputs = stages[:, NX:NX + N_INPUT]
            a = float(np.clip(inputs[0, 0], p.a_min, p.a_max))
            delta = float(np.clip(inputs[0, 1], p.delta_min, p.delta_max))
            gap = (lead - traj[:, 0]) if active else np.full(T + 1, np.inf)
            self._w = w
            self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
            res = ControlResult(a, delta, traj, inputs, gap, status, (time.perf_counter() - t0) * 1e3,
                                False, int(stats.get("iter_count", -1)), float(sol["f"]))
            self._last = res
            return res
        except Exception as exc:  # noqa: BLE001 - faults must not reach the closed loop
            self.n_fallbacks += 1
            self.reset()
            log.warning("control fallback (%s): keep lane, brake", exc)
            a, delta = self.safe_command(X0 if X0.size == N_STATE else np.full(N_STATE, np.nan))
            nan_traj = np.full((T + 1, N_STATE), np.nan)
            return ControlResult(a, delta, nan_traj, np.full((T, N_INPUT), np.nan), np.full(T + 1, np.nan),
                                 f"fallback: {exc}", (time.perf_counter() - t0) * 1e3, True)
