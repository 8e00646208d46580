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

Branches (``branches=contingency``; project's choice, not in the paper): the NLP holds one copy of the
above per branch, the **nominal** branch against the lanes' envelopes with every vehicle at its most
likely mode and the **contingency** branch against every credible mode (:mod:`controller.loop.lanes`),
sharing their first ``n_shared`` inputs (non-anticipativity ``U^1_k = U^0_k``, k < n_shared, so their
states coincide up to ``X_n_shared``), at the expected cost ``(1 - p_c) J_nom + p_c J_c``. Over the shared
states the nominal branch's hinges take the contingency's too (the nearer leader, the farther rear
bound): the first inputs keep the gap against every credible mode at full weight, each branch after
them only against its own envelopes. A step without a contingency (the branches coincide: frozen time,
one mode per vehicle) is solved by the one-branch NLP, which is then the single plan exactly.

How it is solved (``scheme``): ``converged`` solves this NLP to convergence every call; ``rti`` takes one
Gauss-Newton SQP step on the very same NLP from the shifted previous solution (real-time iteration,
:mod:`controller.mpc.rti`, HPIPM on the OCP structure above) and solves to convergence only when that
step's QP fails or leaves a constraint residual above ``rti_max_residual`` (and at the first call).

Faults never raise: a solver error, a non-converged / infeasible solve or a non-finite result returns a
safe keep-lane command (:meth:`LaneChangeController.safe_command`) with ``fallback=True`` and increments
``n_fallbacks``.
"""

from __future__ import annotations

import dataclasses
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
# With branches (Stages), x_k and w_k hold one such block per branch, one after the other.
NX = N_STATE + N_INPUT  # augmented state
NW = N_INPUT + 3  # stage controls
N_PATH = 4  # path constraints per stage and branch: hinge, speed low, speed high, rear hinge
NG = NX + N_PATH  # per-stage constraints: dynamics (NX), then the path constraints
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
BRANCHES = ("single", "contingency")  # control.branches: one plan, or a nominal and a contingency branch
MIN_BRANCH_WEIGHT = 0.01
"""Smallest probability weight a branch's cost gets (``p_c`` clipped to ``[this, 1 - this]``), so that each
branch's inputs after the shared prefix stay determined by its own cost."""


def _x_at(k: int) -> slice:
    """Where ``x_k`` lies in the stage-ordered variable vector (one branch)."""
    return slice(k * NSTAGE, k * NSTAGE + NX)


def _w_at(k: int) -> slice:
    """Where ``w_k`` lies in the stage-ordered variable vector (one branch)."""
    return slice(k * NSTAGE + NX, (k + 1) * NSTAGE)


@dataclass(frozen=True)
class Stages:
    """Stage layout with ``B`` branches: ``x_k = [x^0_k, .., x^{B-1}_k]``, ``w_k = [w^0_k, .., w^{B-1}_k]``
    and per stage ``g_k = [dynamics^0..B-1, path^0..B-1, non-anticipativity]``, the last ``N_INPUT (B - 1)``
    rows ``U^b_k - U^0_k`` (= 0 on the shared stages k < n_shared, idle after). ``B = 1`` is the
    module-level layout."""

    B: int

    @property
    def nx(self) -> int:
        return self.B * NX

    @property
    def nw(self) -> int:
        return self.B * NW

    @property
    def ng(self) -> int:
        return self.nx + self.B * N_PATH + (self.B - 1) * N_INPUT

    @property
    def nstage(self) -> int:
        return self.nx + self.nw

    def x_at(self, k: int) -> slice:
        """Where ``x_k`` (every branch's) lies in the variable vector."""
        return slice(k * self.nstage, k * self.nstage + self.nx)

    def w_at(self, k: int) -> slice:
        """Where ``w_k`` (every branch's) lies in the variable vector."""
        return slice(k * self.nstage + self.nx, (k + 1) * self.nstage)

    @staticmethod
    def state(b: int) -> slice:
        """Branch ``b``'s bicycle state ``X^b_k`` in ``x_k``."""
        return slice(b * NX, b * NX + N_STATE)

    @staticmethod
    def block(b: int, size: int) -> slice:
        """Branch ``b``'s block of ``size`` entries (``NX`` in ``x_k``, ``NW`` in ``w_k``)."""
        return slice(b * size, (b + 1) * size)

    def variables_of(self, b: int, T: int) -> np.ndarray:
        """Indices of branch ``b``'s variables in the whole vector, in the one-branch layout's order."""
        k = np.arange(T)[:, None] * self.nstage
        stage = np.hstack(
            [k + np.arange(b * NX, (b + 1) * NX), k + self.nx + np.arange(b * NW, (b + 1) * NW)]
        )
        return np.concatenate([stage.reshape(-1), T * self.nstage + np.arange(b * NX, (b + 1) * NX)])

    def constraints_of(self, b: int, T: int) -> np.ndarray:
        """Indices of branch ``b``'s constraints (dynamics, path) in ``g``, in the one-branch order."""
        k = np.arange(T)[:, None] * self.ng
        dyn = k + np.arange(b * NX, (b + 1) * NX)
        path = k + self.nx + np.arange(b * N_PATH, (b + 1) * N_PATH)
        return np.hstack([dyn, path]).reshape(-1)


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
    branches: str = "single"  # project's choice: "single" (one plan) or "contingency" (nominal + contingency)
    n_shared_s: float = 0.8  # s, project's choice: the branches' shared first inputs (non-anticipativity)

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
        if self.branches not in BRANCHES:
            raise ValueError(f"control.branches '{self.branches}' unknown: use one of {list(BRANCHES)}")
        steps = self.n_shared_s / self.T_s
        if not (1 <= round(steps) <= self.T - 1 and abs(steps - round(steps)) < 1e-6):
            raise ValueError(
                f"control.n_shared_s = {self.n_shared_s} s must be a whole number of T_s = {self.T_s} s "
                f"steps between 1 and T - 1 = {self.T - 1}"
            )

    @property
    def n_branches(self) -> int:
        """Branches the NMPC plans: 1 (``single``) or 2 (nominal, contingency)."""
        return 1 if self.branches == "single" else 2

    @property
    def n_shared(self) -> int:
        """Steps of shared inputs ``U_0..U_{n_shared - 1}`` (so shared states ``X_0..X_{n_shared}``)."""
        return round(self.n_shared_s / self.T_s)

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
    is ready ``prepare_ms`` earlier (the feedback latency). With branches ``trajectory``, ``inputs`` and
    ``leader_gap`` are the nominal branch's, ``rear_gap`` the smaller of the branches' at each step, and
    ``branch_trajectories`` / ``branch_inputs`` every branch's (None where the step was the single plan).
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
    branch_trajectories: np.ndarray | None = None  # (B, T + 1, 6) every branch's states (branches only)
    branch_inputs: np.ndarray | None = None  # (B, T, 2) every branch's planned [a, delta] (branches only)
    p_c: float = 0.0  # the contingency branch's cost weight (0: single)


@dataclass(frozen=True)
class Contingency:
    """The contingency branch's surroundings (``control.branches=contingency``), as :meth:`solve`'s own
    arguments: the leader's predicted front bumper per step, during a change the target lane's follower
    and its speed (NaN at steps without one, or None), and ``p``: the contingency's probability p_c, the
    weight of its cost (the nominal's is 1 - p_c)."""

    leader_pos: np.ndarray | None
    follower_pos: np.ndarray | None = None
    follower_speed: np.ndarray | None = None
    p: float = 0.0


def _build_nlp(vp: VehicleParams, p: ControlParams, y_min: float, y_max: float) -> tuple[dict, dict]:
    """The multiple-shooting NLP (stage-ordered for fatrop) and its constant bounds, one block per branch
    (``p.n_branches``; :class:`Stages`)."""
    T, B = p.T, p.n_branches
    st = Stages(B)
    F = casadi_rk4(vp, p.T_s)

    # ---- parameters: the target lane's center; per branch the leader's predicted rear bumper and the
    #      follower's bound; with branches, each branch's probability weight -------------------------------
    y_ref = ca.SX.sym("y_ref")
    active, lead, rear_on, rear = [], [], [], []
    for b in range(B):
        tag = "" if B == 1 else f"_{b}"
        active.append(ca.SX.sym(f"leader_active{tag}", T + 1))  # per step: 1 with a leader, 0 without
        lead.append(ca.SX.sym(f"leader_rear{tag}", T + 1))  # leader_pos - leader_length at k = 0..T
        rear_on.append(ca.SX.sym(f"follower_active{tag}", T + 1))  # 1 with a target-lane follower
        rear.append(ca.SX.sym(f"rear_bound{tag}", T + 1))  # f_k + b + d_des,r,k: the smallest ego x
    weight = ca.SX.sym("branch_weight", B) if B > 1 else None  # p_nominal, p_c
    blocks = [y_ref] + [v for b in range(B) for v in (active[b], lead[b], rear_on[b], rear[b])]
    par = ca.vertcat(*blocks, *([weight] if B > 1 else []))

    # ---- variables: augmented states x_0..x_T and stage controls w_0..w_{T-1}, every branch's -----------
    xs = [ca.SX.sym(f"x_{k}", st.nx) for k in range(T + 1)]
    ws = [ca.SX.sym(f"w_{k}", st.nw) for k in range(T)]
    xb = [[x[st.block(b, NX)] for x in xs] for b in range(B)]  # branch b's x^b_k
    wb = [[w[st.block(b, NW)] for w in ws] for b in range(B)]  # branch b's w^b_k

    # ---- dynamics: X_{k+1} = F(X_k, U_k), one RK4 step per T_s; U_k becomes x_{k+1}'s previous input -----
    X_next = [[F(xb[b][k][STATE], wb[b][k][INPUT]) for k in range(T)] for b in range(B)]
    dynamics = [
        xs[k + 1] - ca.vertcat(*[ca.vertcat(X_next[b][k], wb[b][k][INPUT]) for b in range(B)])
        for k in range(T)
    ]

    # ---- hinge and soft speed bounds, on the state each stage's input reaches (every branch its own);
    #      non-anticipativity: every branch's input equals the nominal's on the shared stages ------------
    path = []
    for k in range(T):
        rows = []
        for b in range(B):
            _, _, s_l, sigma, s_r = ca.vertsplit(wb[b][k])
            x_next, _, _, u_next, _, _ = ca.vertsplit(X_next[b][k])
            d_l = lead[b][k + 1] - x_next  # bumper-to-bumper gap to the leader
            d_des = p.d_safe + p.t_h * u_next if p.t_h else p.d_safe  # the hinge's desired gap d_des,k+1
            rows += [
                s_l - active[b][k + 1] * (d_des - d_l),  # s_l >= d_des - d_l (with a leader)
                u_next + sigma,  # v_min <= u + sigma
                u_next - sigma,  # u - sigma <= v_max
                s_r - rear_on[b][k + 1] * (rear[b][k + 1] - x_next),  # s_r >= d_des,r - d_r (with a follower)
            ]
        rows += [wb[b][k][INPUT] - wb[0][k][INPUT] for b in range(1, B)]  # U^b_k - U^0_k
        path.append(ca.vertcat(*rows))

    # ---- cost (paper, eq. J of Lane-change Control): inputs and their changes per stage, state from k = 1;
    #      with branches the expected cost sum_b p_b J_b ---------------------------------------------------
    def tracking(x_k: ca.SX) -> ca.SX:
        _, y, _, u, _, _, _, _ = ca.vertsplit(x_k)
        return p.lambda_v * (u - p.v_ref) ** 2 + p.lambda_y * (y - y_ref) ** 2

    def branch_cost(x: list[ca.SX], w: list[ca.SX]) -> ca.SX:
        J = 0
        for k in range(T):
            a, delta, s_l, sigma, s_r = ca.vertsplit(w[k])
            a_prev, delta_prev = ca.vertsplit(x[k][PREV_INPUT])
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
                J += tracking(x[k])
        return J + tracking(x[T])

    if B == 1:
        J = branch_cost(xb[0], wb[0])
    else:
        J = sum(weight[b] * branch_cost(xb[b], wb[b]) for b in range(B))

    # ---- the NLP, stage by stage: w = [x_0, w_0, x_1, ..., x_T], g = [dynamics_k, path_k for each k] -----
    w = [xs[0]] + [v for k in range(T) for v in (ws[k], xs[k + 1])]
    g = [c for k in range(T) for c in (dynamics[k], path[k])]
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
    return nlp, _bounds(p, B, y_min, y_max)


def _bounds(p: ControlParams, B: int, y_min: float, y_max: float) -> dict:
    """The NLP's constant bounds (``lbx``, ``ubx``, ``lbg``, ``ubg``) with ``B`` branches."""
    T, st = p.T, Stages(B)

    # ---- bounds: a and delta (paper, Constraints), slacks >= 0, the road's edges on y ---------------------
    # x_0 is left free here: each call fixes it to the measurement (LaneChangeController.solve).
    lb_x0, ub_x0 = np.full(st.nx, -np.inf), np.full(st.nx, np.inf)
    lb_x, ub_x = np.full(NX, -np.inf), np.full(NX, np.inf)
    lb_x[State.y], ub_x[State.y] = y_min, y_max
    lb_w, ub_w = np.zeros(NW), np.full(NW, np.inf)
    lb_w[Control.a], ub_w[Control.a] = p.a_min, p.a_max
    lb_w[Control.delta], ub_w[Control.delta] = p.delta_min, p.delta_max
    lb_x, ub_x, lb_w, ub_w = (np.tile(v, B) for v in (lb_x, ub_x, lb_w, ub_w))
    # per stage: dynamics (= 0), then per branch hinge (>= 0), speed low (>= v_min), speed high (<= v_max),
    # rear (>= 0); then the non-anticipativity rows (= 0 on the shared stages, idle after)
    lb_path = np.tile([0.0, p.v_min, -np.inf, 0.0], B)
    ub_path = np.tile([np.inf, np.inf, p.v_max, np.inf], B)
    n_na = (B - 1) * N_INPUT
    spread = np.array([p.a_max - p.a_min, p.delta_max - p.delta_min])  # the widest U^b - U^0 in the box
    lbg, ubg = [], []
    for k in range(T):
        # after the prefix the rows are left idle by bounds twice the widest input difference (finite,
        # never active)
        free = 0.0 if k < p.n_shared else 2.0 * np.tile(spread, B - 1)
        lbg.append(np.concatenate([np.zeros(st.nx), lb_path, -free * np.ones(n_na)]))
        ubg.append(np.concatenate([np.zeros(st.nx), ub_path, free * np.ones(n_na)]))
    # on the shared stages the other branches' inputs and the states they reach equal the nominal's, whose
    # bounds are theirs: bounding them again would make the active bounds linearly dependent (a_min
    # reached in every branch at once), which interior-point solvers handle poorly
    lbs, ubs = [lb_x0], [ub_x0]
    for k in range(T):
        for lo, hi, size in ((lb_w, ub_w, NW), (lb_x, ub_x, NX)):
            lo, hi = lo.copy(), hi.copy()
            if k < p.n_shared:
                lo[size:], hi[size:] = -np.inf, np.inf
                if size == NW:  # the slacks stay >= 0 (each branch's own)
                    for b in range(1, B):
                        lo[b * NW + N_INPUT : (b + 1) * NW] = 0.0
            lbs.append(lo)
            ubs.append(hi)
    return {
        "lbx": np.concatenate(lbs),
        "ubx": np.concatenate(ubs),
        "lbg": np.concatenate(lbg),
        "ubg": np.concatenate(ubg),
    }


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
        self.stages = Stages(params.n_branches)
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
                OCPStructure(
                    N=params.T, nx=self.stages.nx, nu=self.stages.nw, ng=self.stages.ng - self.stages.nx
                ),
                params.rti_qp_solver,
                params.rti_qp_options,
                (params.compiler, params.codegen_flags, params.cache_dir) if params.codegen else None,
            )
            self.solver_name = f"rti:{params.rti_qp_solver}" + ("+codegen" if self.rti.compiled else "")
        self.n_rti_steps = 0  # inputs given by an RTI step
        self.n_rti_fallbacks = 0  # RTI steps replaced by the converged solve (QP trouble, residual)
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        # branches: a step whose branches coincide (no contingency, p_c = 0: frozen time, one mode) is
        # the single plan, solved by the one-branch NLP; the warm start passes between the two
        self.single: LaneChangeController | None = None
        self._branched_last = True
        if self.stages.B > 1:
            self.single = LaneChangeController(dataclasses.replace(params, branches="single"), vehicle, road)

    # ------------------------------------------------------------------ helpers
    def reset(self) -> None:
        """Forget the warm start (e.g. after a teleport)."""
        self._w = self._lam_g = None
        if self.rti is not None:
            self.rti.reset()
        if self.single is not None:
            self.single.reset()

    def _switch(self, branched: bool) -> None:
        """Pass the warm start between the branched and the one-branch NLP when the step's kind changes:
        the nominal branch's solution to the one-branch NLP, the one-branch solution to every branch (its
        multipliers shared equally); the RTI then restarts with a converged solve."""
        if branched == self._branched_last or self.single is None:
            return
        self._branched_last = branched
        one, st, T = self.single, self.stages, self.params.T
        for c in (self, one):
            if c.rti is not None:
                c.rti.reset()
        if branched:
            if one._w is None:
                self._w = self._lam_g = None
                return
            self._w, self._lam_g = np.zeros(st.nx + T * st.nstage), np.zeros(T * st.ng)
            for b in range(st.B):
                self._w[st.variables_of(b, T)] = one._w
                self._lam_g[st.constraints_of(b, T)] = one._lam_g / st.B
        elif self._w is not None:
            one._w = self._w[st.variables_of(0, T)]
            one._lam_g = self._lam_g[st.constraints_of(0, T)] * st.B
        else:
            one._w = one._lam_g = None

    def _solve_single(self, *args) -> ControlResult:
        """A step whose branches coincide, by the one-branch NLP (its counters added to this one's)."""
        one = self.single
        assert one is not None
        self._switch(branched=False)
        before = (one.n_fallbacks, one.n_retries, one.n_rti_steps, one.n_rti_fallbacks)
        res = one.solve(*args)
        self.n_solves += 1
        self.n_fallbacks += one.n_fallbacks - before[0]
        self.n_retries += one.n_retries - before[1]
        self.n_rti_steps += one.n_rti_steps - before[2]
        self.n_rti_fallbacks += one.n_rti_fallbacks - before[3]
        return res

    def _initial_guess(self, X0: np.ndarray, U_prev: np.ndarray) -> np.ndarray:
        """Straight ahead in the current lane at the measured speed, the previous input held at stage 0
        (every branch alike)."""
        p, T, st = self.params, self.params.T, self.stages
        w = np.zeros(st.nx + T * st.nstage)
        for k in range(T + 1):
            xk = np.concatenate([X0, U_prev])
            xk[State.x] = X0[State.x] + X0[State.u] * p.T_s * k
            if k > 0:
                xk[[State.phi, State.v, State.omega]] = 0.0
            w[st.x_at(k)] = np.tile(xk, st.B)
        w0 = np.zeros(NW)
        w0[INPUT] = U_prev
        w[st.w_at(0)] = np.tile(w0, st.B)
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
        T, st = self.params.T, self.stages
        lbx, ubx = self._bounds["lbx"].copy(), self._bounds["ubx"].copy()
        lbx[st.x_at(0)] = ubx[st.x_at(0)] = x0_aug
        if self._w is None:
            w0 = self._initial_guess(X0, U_prev)
            lam_g0 = np.zeros(T * st.ng)
        else:
            w0 = self._shift(self._w, st.nstage, st.nx)
            w0[st.x_at(0)] = x0_aug
            lam_g0 = self._shift(self._lam_g, st.ng, 0)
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
            args.update(x0=self._initial_guess(X0, U_prev), lam_g0=np.zeros(T * st.ng))
            args["x0"][st.x_at(0)] = x0_aug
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
        contingency: Contingency | None = None,
    ) -> ControlResult:
        """One NMPC step.

        ``state``: the measured bicycle state; ``y_ref``: the target lane's center
        (``road.lane_center(lane)``); ``leader_pos``: predicted front-bumper x of the (target-lane)
        leader, ``(T + 1,)`` at ``T_s`` spacing, index 0 = now, NaN at steps without one, or None;
        ``u_prev``: the input applied at the previous step ``[a, delta]``; ``follower_pos``,
        ``follower_speed``: the target lane's predicted follower during a lane change (front bumper x and
        speed, ``(T + 1,)``, NaN at steps without one, or None), kept behind the rear gap when
        ``lambda_r > 0``. With ``branches=contingency`` these are the nominal branch's, and
        ``contingency`` the contingency branch's; without one (or with ``p <= 0``) the branches coincide
        and the one-branch NLP solves the step (:attr:`single`). A single-branch controller refuses a
        ``contingency``. Returns a
        :class:`ControlResult`; never raises.
        """
        if self.single is not None and (contingency is None or contingency.p <= 0):
            return self._solve_single(
                state, y_ref, leader_pos, leader_length, u_prev, follower_pos, follower_speed
            )
        self._switch(branched=True)
        t0 = time.perf_counter()
        p, T, st = self.params, self.params.T, self.stages
        X0 = state.to_array() if isinstance(state, VehicleState) else np.asarray(state, float).reshape(-1)
        U_prev = np.asarray(u_prev, dtype=float).reshape(-1)
        self.n_solves += 1
        try:
            if X0.size != N_STATE or not np.all(np.isfinite(X0)) or not np.all(np.isfinite(U_prev)):
                raise ValueError(f"non-finite or malformed state/input {X0}, {U_prev}")
            if contingency is not None and st.B == 1:
                raise ValueError("a contingency branch needs control.branches=contingency")
            hinges = [self._hinges(leader_pos, leader_length, follower_pos, follower_speed)]
            weights: list[float] = []
            if st.B > 1:
                c = contingency
                assert c is not None
                hinges.append(self._hinges(c.leader_pos, leader_length, c.follower_pos, c.follower_speed))
                hinges[0] = self._shared_prefix(hinges[0], hinges[1])
                p_c = min(max(c.p, MIN_BRANCH_WEIGHT), 1 - MIN_BRANCH_WEIGHT)
                weights = [1.0 - p_c, p_c]
            x0_aug = np.tile(np.concatenate([X0, U_prev]), st.B)
            par = np.concatenate([[y_ref]] + [np.concatenate(h[:4]) for h in hinges] + [weights])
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
            stages = w[: -st.nx].reshape(T, st.nstage)  # row k: [x_k, w_k]
            last = w[st.x_at(T)]
            trajs = np.stack(
                [np.vstack([stages[:, st.state(b)], last[st.state(b)][None, :]]) for b in range(st.B)]
            )
            inputs = np.stack([stages[:, st.nx + b * NW :][:, INPUT] for b in range(st.B)])
            a = float(np.clip(inputs[0, 0, Input.a], p.a_min, p.a_max))
            delta = float(np.clip(inputs[0, 0, Input.delta], p.delta_min, p.delta_max))
            gap = np.where(hinges[0][0] > 0, hinges[0][1] - trajs[0][:, State.x], np.inf)
            rear_gap = np.min(
                [
                    np.where(np.isfinite(h[4]), traj[:, State.x] - self.vehicle.b - h[4], np.inf)
                    for h, traj in zip(hinges, trajs, strict=True)
                ],
                axis=0,
            )
            self._w, self._lam_g = w, lam_g
            prepare_ms = 0.0
            if self.rti is not None:  # preparation of the next step, before its measurement arrives
                t_prep = time.perf_counter()
                w_bar = self._shift(w, st.nstage, st.nx)
                w_bar[st.x_at(0)] = w[st.x_at(1)]  # the state predicted for the next measurement
                self.rti.prepare(w_bar, par)
                prepare_ms = (time.perf_counter() - t_prep) * 1e3
            return ControlResult(
                a=a,
                delta=delta,
                trajectory=trajs[0],
                inputs=inputs[0],
                leader_gap=gap,
                status=status,
                solve_ms=(time.perf_counter() - t0) * 1e3,
                fallback=False,
                iterations=iterations,
                cost=cost,
                scheme=scheme,
                prepare_ms=prepare_ms,
                rear_gap=rear_gap,
                branch_trajectories=trajs if st.B > 1 else None,
                branch_inputs=inputs if st.B > 1 else None,
                p_c=weights[1] if contingency is not None else 0.0,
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

    def _hinges(
        self,
        leader_pos: np.ndarray | None,
        leader_length: float,
        follower_pos: np.ndarray | None,
        follower_speed: np.ndarray | None,
    ) -> tuple[np.ndarray, ...]:
        """One branch's hinge parameters ``(active, lead, rear_on, rear, rear_front)``: the leader's
        presence and rear bumper per step, the follower's presence (0 with ``lambda_r = 0``) and the
        smallest ego x keeping the rear gap, and the follower's front bumper (NaN where none)."""
        p, T = self.params, self.params.T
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
        return active, lead, rear_on, rear, rear_front

    def _shared_prefix(self, nominal: tuple[np.ndarray, ...], contingency: tuple[np.ndarray, ...]) -> tuple:
        """The nominal branch's hinges with the contingency's over the shared states ``X_1..X_{n_shared}``
        (the nearer leader, the farther rear bound): the branches' states coincide there, so the shared
        prefix keeps the gap against every credible mode at full weight."""
        act_n, lead_n, on_n, rear_n, front_n = nominal
        act_c, lead_c, on_c, rear_c, _ = contingency
        k = slice(1, self.params.n_shared + 1)
        act, lead, on, rear = act_n.copy(), lead_n.copy(), on_n.copy(), rear_n.copy()
        nan = np.nan
        lead[k] = np.fmin(np.where(act_n[k] > 0, lead_n[k], nan), np.where(act_c[k] > 0, lead_c[k], nan))
        rear[k] = np.fmax(np.where(on_n[k] > 0, rear_n[k], nan), np.where(on_c[k] > 0, rear_c[k], nan))
        act[k], on[k] = np.maximum(act_n[k], act_c[k]), np.maximum(on_n[k], on_c[k])
        lead[k], rear[k] = np.nan_to_num(lead[k], nan=0.0), np.nan_to_num(rear[k], nan=0.0)
        return act, lead, on, rear, front_n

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
