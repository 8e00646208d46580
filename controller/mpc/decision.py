"""Lane-change decision: one point-mass MPC per candidate lane and Algorithm 1 (paper, Lane-change Decision).

Model (paper, eqs. s(k+1) .. j(k+1), Table I): ``x = [s, v, a, j]``, ``u = a``::

    s(k+1) = s(k) + v(k) T_s,   v(k+1) = v(k) + a(k) T_s,   a(k+1) = u(k),   j(k+1) = (a(k+1) - a(k)) / T_s

Lane cost (paper, eq. "cost function in MLACC"; averaged over the T + 1 steps l = 0..T when
``average_over_horizon``, the project's reading under which the paper's J_th = 0.3 is meaningful)::

    J = sum_l |v - v_ref| / v_ref + lambda_j |j| + lambda_1 m1 + lambda_2 m2
    m1 = max(0, (ds_d - ds) / ds_ref),        ds_d = d0 + t_h v
    m2 = max(0, (ds_df - ds_f) / ds_ref),     ds_df = d0 + t_h v_f,   m2 = 0 in the current lane

with bumper-to-bumper gaps ``ds = leader_pos - leader_length - s`` and ``ds_f = s - b - follower_pos``
(every position is a front bumper's, as in the recorder's coordinates: docs/data.md).

Exact LP. ``|.|`` and ``max(0, .)`` are replaced by slack variables ``e >= +-(.)``, ``m >= (.)``,
``m >= 0`` that the minimisation pushes onto the kinks, so the optimum of the LP *is* the optimum of
the paper's piecewise-linear cost (no smoothing). The LP is sparse (states and slacks per step) and its
matrix, cost vector and sparsity depend only on the parameters (condensed on the inputs; one LP per
lane shape: with/without leader, with/without follower): it is built once, and each call only sets
bounds (the current state, the predicted leader/follower positions). Solved by HiGHS: by default through
its own Python API ``highspy``, one persistent instance per lane slot and shape whose dual simplex
restarts from the previous call's optimal basis (closed loop: nearly the same LP, 0.1 s later; about
6 iterations instead of about 240 cold); else (config ``lp_solver``, or ``highspy`` missing) cold through
``casadi.conic``. Either way the optimum of the same LP (the back-ends: :mod:`controller.mpc.lp`).

Hard constraints (paper, Constraints): ``ds > 2b`` (``ds_min``) against the leader and, in a target lane,
``ds_f > 2b`` against the follower, imposed on the steps ``k >= 3`` up to T. ``s(1)`` and ``s(2)`` follow
from the current state alone (the input u(0) reaches the position first at k = 3), so the current gap
and the next two cannot be changed by the decision; they still enter the cost. ``a`` in
``[a_min, a_max]`` on every planned step. A lane whose constraints cannot be met gets ``J = +inf``.
The follower in the current lane is ignored entirely (cost and constraint: paper, "When ego vehicle
stays in its current lane, the following vehicle should be ignored").

Lane selection (paper, Optimal Lane Selection, Algorithm 1): a change is *considered* only when the
current lane's leader constrains the ego within the horizon (:meth:`LaneChangeDecision.considered`: its
predicted gap to the ego going on at its current speed falls below ``ds_ref`` at some step); then, if
``J_c > J_th``, the neighbour lanes that exist on the road and whose leader and follower are both
farther than ``d_safe = 3b`` when they become the lane's leader or follower in the prediction
(:meth:`LaneChangeDecision.admissible`; now, for a vehicle there now) are evaluated and compared with
the factor ``(1 + k_p)``. When the chosen lane has no finite plan the decision falls back (keep the
lane, brake) and says why (:data:`FALLBACK_REASONS`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from controller.mpc.lp import BASIC, HIGHSPY, LOWER, UPPER, CasadiLP, HighspyLP, resolve_lp_solver
from datagen.road import LEFT, Road

log = logging.getLogger(__name__)

RIGHT = -LEFT
KEEP = 0

NOT_CONSIDERED = "not_considered"
"""Fallback reason: the kept lane has no finite plan and a change was not considered (its leader does not
constrain the ego within ``ds_ref`` over the horizon), so no neighbour lane was evaluated."""
NO_ADMISSIBLE_LANE = "no_admissible_lane"
"""Fallback reason: a change was considered but no neighbour lane exists on the road or meets the
``d_safe`` condition, so no lane was left to evaluate."""
LP_INFEASIBLE = "lp_infeasible"
"""Fallback reason: a change was considered and the admissible neighbour lanes were evaluated, but none
of their LPs (nor the kept lane's) has a finite plan (infeasible hard constraints, or a solver error)."""
FALLBACK_REASONS = (NOT_CONSIDERED, NO_ADMISSIBLE_LANE, LP_INFEASIBLE)
"""Why :meth:`LaneChangeDecision.decide` fell back (:attr:`Decision.fallback_reason`)."""


@dataclass(frozen=True)
class DecisionParams:
    """Decision MPC parameters (conf/controller/decision.yaml; paper Table I, Constraints, Algorithm 1)."""

    v_ref: float  # m/s, Table I
    t_h: float  # s, Table I
    d0: float  # m, Table I
    lambda_j: float  # Table I
    lambda_1: float  # Table I
    lambda_2: float  # Table I
    ds_ref: float  # m, Table I / cost function
    J_th: float  # Table I
    k_p: float  # Table I
    T: int  # steps, Table I
    T_s: float  # s, Modelling
    b: float  # m, ego length (Constraints)
    ds_min: float  # m, Constraints: ds > 2b, ds_f > 2b
    d_safe: float  # m, Optimal Lane Selection: d_safe = 3b
    a_min: float  # m/s^2, Constraints
    a_max: float  # m/s^2, Constraints
    average_over_horizon: bool  # project's choice: divide the sums by T + 1 so that J_th = 0.3 applies
    evaluate_all_lanes: bool  # project's choice: also solve neighbours Algorithm 1 does not need
    lp_solver: str  # project's choice: "highspy" or a casadi.conic plugin ("highs")
    lp_fallback_solver: str  # project's choice: casadi.conic plugin if highspy is missing
    lp_warm_start: bool  # project's choice: highspy keeps each lane slot's basis
    lp_solver_options: dict  # project's choice: options per back-end ("highs": casadi.conic, "highspy")
    lp_crash_start: bool  # project's choice (highspy): solves without a usable basis start from crash_basis
    lp_crash_options: dict  # project's choice (highspy): options of the solves from the crash basis
    lp_warm_max_change: (
        float  # m, project's choice (highspy): scene change beyond which the crash basis is used
    )
    feasibility_tol: float  # project's choice: slack on the recomputed constraints in checks

    def __post_init__(self) -> None:
        if self.T < 3 or self.T_s <= 0 or self.v_ref <= 0 or self.ds_ref <= 0:
            raise ValueError(f"decision: need T >= 3, T_s > 0, v_ref > 0, ds_ref > 0, got {self}")
        if not self.a_min < 0 < self.a_max:
            raise ValueError(f"decision: need a_min < 0 < a_max, got {self.a_min}, {self.a_max}")

    @property
    def weight(self) -> float:
        """Per-step weight of the sums: 1 / (T + 1) when averaging, else 1."""
        return 1.0 / (self.T + 1) if self.average_over_horizon else 1.0

    @property
    def first_constrained_step(self) -> int:
        """First step whose position the input can change (u(0) -> a(1) -> v(2) -> s(3))."""
        return 3


@dataclass
class LaneScene:
    """One candidate lane as the decision sees it (positions are front bumpers, along +x, metres).

    ``leader_pos`` / ``follower_pos`` are predicted positions over the horizon, shape ``(T + 1,)``,
    index 0 = now, ``T_s`` apart (produced by a predictor elsewhere); ``None`` = no such vehicle; NaN at
    a step = no such vehicle at that step (a predicted lane envelope: a vehicle that arrives in or leaves
    the lane during the horizon), its gap term and gap bound are then idle there.
    ``follower_speed`` (``(T + 1,)``) feeds ``ds_d,f = d0 + t_h v_f``; when missing it is taken from the
    finite differences of ``follower_pos``. ``leader_id`` / ``follower_id`` (optional) say which vehicle
    the envelope is at each step, so that the admissibility check sees a nearer vehicle that replaces
    another one mid-horizon; without them a vehicle is taken to enter where the envelope starts after
    NaN steps.
    """

    lane: int
    leader_pos: np.ndarray | None = None
    leader_length: float = 5.0
    follower_pos: np.ndarray | None = None
    follower_speed: np.ndarray | None = None
    follower_length: float = 5.0
    leader_id: np.ndarray | None = None  # (T + 1,) which vehicle is the leader at each step (-1: none)
    follower_id: np.ndarray | None = None  # (T + 1,) likewise for the follower


@dataclass
class EgoLongState:
    """Ego point-mass state ``x = [s, v, a, j]`` (paper eq. x; s = front-bumper position)."""

    s: float
    v: float
    a: float = 0.0
    j: float = 0.0

    def to_array(self) -> np.ndarray:
        return np.array([self.s, self.v, self.a, self.j], dtype=float)


@dataclass
class LanePlan:
    """Result of one lane's MPC: ``cost`` J (inf if infeasible), ``u_d`` = u(0), and the plan.

    ``trajectory`` is ``(T + 1, 4)`` of ``[s, v, a, j]`` (row 0 = the current state), absolute s.
    """

    lane: int
    cost: float
    u_d: float
    feasible: bool
    status: str
    trajectory: np.ndarray | None = None


@dataclass
class Decision:
    """Output of :meth:`LaneChangeDecision.decide`.

    ``l_sw``: 0 keep, +1 left, -1 right (Algorithm 1); ``u_d``: desired acceleration u(0) of the chosen
    lane's plan, reported but not applied: the closed loop's inputs are the NMPC's
    (:mod:`controller.mpc.control`), which the decision only hands its target lane;
    ``costs``: J per l_sw in {-1, 0, +1}, inf where infeasible / absent / not evaluated;
    ``considered``: the current leader constrains the ego within the horizon
    (:meth:`LaneChangeDecision.considered`); ``fallback``: no finite plan for the kept lane (or a solver
    error), ``u_d`` is then the safe ``a_min`` brake, and ``fallback_reason`` says why (one of
    :data:`FALLBACK_REASONS`; ``""`` without a fallback).
    """

    l_sw: int
    u_d: float
    costs: dict[int, float]
    considered: bool
    fallback: bool
    solve_ms: float
    plans: dict[int, LanePlan] = field(default_factory=dict)
    fallback_reason: str = ""


# ----------------------------------------------------------------------------- pure maths


def leader_gap(s: np.ndarray | float, leader_pos: np.ndarray | float, leader_length: float) -> np.ndarray:
    """Bumper-to-bumper gap to the leader, ``ds = leader_pos - leader_length - s``."""
    return np.asarray(leader_pos, dtype=float) - leader_length - np.asarray(s, dtype=float)


def follower_gap(s: np.ndarray | float, follower_pos: np.ndarray | float, b: float) -> np.ndarray:
    """Bumper-to-bumper gap to the follower, ``ds_f = s - b - follower_pos``."""
    return np.asarray(s, dtype=float) - b - np.asarray(follower_pos, dtype=float)


def desired_gap(v: np.ndarray | float, params: DecisionParams) -> np.ndarray:
    """``ds_d = d0 + t_h v`` (and ``ds_d,f`` with the follower's speed)."""
    return params.d0 + params.t_h * np.asarray(v, dtype=float)


def point_mass_rollout(x0: np.ndarray, u: np.ndarray, T_s: float) -> np.ndarray:
    """Roll the paper's ``x(k+1) = A x(k) + B u(k)`` from ``x0 = [s, v, a, j]``; returns ``(len(u)+1, 4)``."""
    out = np.empty((len(u) + 1, 4))
    out[0] = x0
    for k, uk in enumerate(u):
        s, v, a, _ = out[k]
        out[k + 1] = (s + v * T_s, v + a * T_s, uk, (uk - a) / T_s)
    return out


def follower_speed_of(scene: LaneScene, T_s: float) -> np.ndarray | None:
    """The follower's speed over the horizon: given, or the finite differences of its positions."""
    if scene.follower_pos is None:
        return None
    if scene.follower_speed is not None:
        return np.asarray(scene.follower_speed, dtype=float)
    f = np.asarray(scene.follower_pos, dtype=float)
    return np.gradient(f, T_s) if f.size > 1 else np.zeros_like(f)


def lane_cost(trajectory: np.ndarray, scene: LaneScene, params: DecisionParams, current: bool) -> float:
    """The paper's lane cost J of a given ``[s, v, a, j]`` trajectory ``(T + 1, 4)`` (numpy, no LP)."""
    s, v, _, j = trajectory.T
    terms = np.abs(v - params.v_ref) / params.v_ref + params.lambda_j * np.abs(j)
    if scene.leader_pos is not None:  # np.fmax: a step without a leader (NaN) adds nothing
        ds = leader_gap(s, scene.leader_pos, scene.leader_length)
        terms = terms + params.lambda_1 * np.fmax(0.0, (desired_gap(v, params) - ds) / params.ds_ref)
    if not current and scene.follower_pos is not None:
        ds_f = follower_gap(s, scene.follower_pos, params.b)
        v_f = follower_speed_of(scene, params.T_s)
        terms = terms + params.lambda_2 * np.fmax(0.0, (desired_gap(v_f, params) - ds_f) / params.ds_ref)
    return float(params.weight * terms.sum())


def lane_constraints_met(
    trajectory: np.ndarray, scene: LaneScene, params: DecisionParams, current: bool
) -> bool:
    """Whether a trajectory satisfies the hard constraints the LP imposes (for checks and tests)."""
    k0 = params.first_constrained_step
    s, _, a, _ = trajectory.T
    tol = params.feasibility_tol
    ok = bool(np.all(a[1:] >= params.a_min - tol) and np.all(a[1:] <= params.a_max + tol))
    if scene.leader_pos is not None:  # NaN: no leader at that step
        ds = leader_gap(s, scene.leader_pos, scene.leader_length)[k0:]
        ok &= bool(np.all(np.isnan(ds) | (ds >= params.ds_min - tol)))
    if not current and scene.follower_pos is not None:
        ds_f = follower_gap(s, scene.follower_pos, params.b)[k0:]
        ok &= bool(np.all(np.isnan(ds_f) | (ds_f >= params.ds_min - tol)))
    return ok


def select_lane(J_c: float, J_r: float, J_l: float, params: DecisionParams) -> int:
    """Algorithm 1's comparison: ``l_sw`` from the three lane costs (inf = unavailable)."""
    if J_c <= params.J_th:
        return KEEP
    if (1 + params.k_p) * J_r < J_c and J_r <= J_l:
        return RIGHT
    if (1 + params.k_p) * J_l < J_c and J_l < J_r:
        return LEFT
    return KEEP


# ----------------------------------------------------------------------------- the LP


class LaneLP:
    """The per-lane decision LP, condensed on the inputs and built once per lane shape.

    Variables ``z = [a(1..T), e_v(1..T), e_j(1..T), m1(1..T)?, m2(1..T)?]`` (m1 only with a leader, m2
    only with a follower in a target lane). With s0 = 0, ``v = c_v + M_v a`` and ``s = c_s + M_s a``
    (the paper's A, B rolled out). Rows (all ``>=`` or ``<=`` a number)::

        e_v >= +-(v - v_ref) / v_ref          e_j >= +-(a_k - a_{k-1}) / T_s
        ds_ref m1 >= d0 + t_h v - ds          ds_ref m2 >= d0 + t_h v_f - ds_f
        ds >= ds_min,  ds_f >= ds_min         (k >= first_constrained_step)
        a_min <= a <= a_max,  e, m >= 0

    The matrix and cost are fixed per shape; a call only sets the row bounds. A step without the leader
    or follower (NaN in its prediction) gets an infinite bound on its rows: the slack's cost pushes it
    to 0 and the gap bound is void there. Solved by
    :class:`HighspyLP` (warm-started HiGHS dual simplex, one per lane slot and shape) or
    :class:`CasadiLP` (``casadi.conic``, cold), per ``lp_solver`` (:func:`resolve_lp_solver`).
    """

    def __init__(self, params: DecisionParams) -> None:
        self.p = params
        T, Ts = params.T, params.T_s
        # v_k = v0 + Ts a0 + Ts sum_{i=1}^{k-1} a_i ;  s_k = s_{k-1} + Ts v_{k-1}
        self.Mv = np.tril(np.full((T, T), Ts), k=-1)
        self.Ms = np.zeros((T, T))
        for k in range(1, T):
            self.Ms[k] = self.Ms[k - 1] + Ts * self.Mv[k - 1]
        # constant parts as linear maps of (v0, a0)
        k = np.arange(1, T + 1)
        self._cv_v0, self._cv_a0 = np.ones(T), np.full(T, Ts)
        self._cs_v0 = Ts * k
        self._cs_a0 = Ts * Ts * (k - 1)
        self.D = (np.eye(T) - np.eye(T, k=-1)) / Ts
        self.backend = resolve_lp_solver(params.lp_solver, params.lp_fallback_solver)
        self._structures: dict[tuple[bool, bool], tuple[sp.csc_matrix, np.ndarray]] = {}
        self._solvers: dict[tuple, CasadiLP | HighspyLP] = {}
        self.n_solves = 0
        self.n_iterations = 0
        self._crash: dict[tuple[bool, bool], tuple[np.ndarray, np.ndarray]] = {}

    def structure(self, leader: bool, follower: bool) -> tuple[sp.csc_matrix, np.ndarray]:
        """The fixed matrix ``A`` (CSC) and cost vector ``c`` of one lane shape (built once)."""
        key = (leader, follower)
        if key in self._structures:
            return self._structures[key]
        p, T = self.p, self.p.T
        k0 = p.first_constrained_step
        nb = 3 + leader + follower
        n = nb * T
        eye = np.eye(T)

        def row(blocks: dict[int, np.ndarray], nrows: int = T) -> np.ndarray:
            r = np.zeros((nrows, n))
            for b_idx, blk in blocks.items():
                r[:, b_idx * T : (b_idx + 1) * T] = blk
            return r

        rows = [
            row({0: -self.Mv / p.v_ref, 1: eye}),
            row({0: self.Mv / p.v_ref, 1: eye}),
            row({0: -self.D, 2: eye}),
            row({0: self.D, 2: eye}),
        ]
        ib = 3
        if leader:
            rows.append(row({0: -(p.t_h * self.Mv + self.Ms), ib: p.ds_ref * eye}))
            ib += 1
        if follower:
            rows.append(row({0: self.Ms, ib: p.ds_ref * eye}))
        if leader:
            rows.append(row({0: self.Ms[k0 - 1 :]}, T - k0 + 1))
        if follower:
            rows.append(row({0: self.Ms[k0 - 1 :]}, T - k0 + 1))
        A = sp.csc_matrix(np.vstack(rows))
        A.eliminate_zeros()
        A.sort_indices()
        w = p.weight
        c = np.concatenate(
            [np.zeros(T), np.full(T, w), np.full(T, w * p.lambda_j)]
            + ([np.full(T, w * p.lambda_1)] if leader else [])
            + ([np.full(T, w * p.lambda_2)] if follower else [])
        )
        self._structures[key] = (A, c)
        return A, c

    def _solver(self, scene: LaneScene, current: bool, leader: bool, follower: bool) -> CasadiLP | HighspyLP:
        """One solver per lane shape and, for highspy, per lane slot (lane, current): that slot's previous
        solve is the closest LP to warm-start from (closed loop: the same lane, 0.1 s later)."""
        slot = (scene.lane, current) if self.backend == HIGHSPY else ()
        key = (*slot, leader, follower)
        if key not in self._solvers:
            A, c = self.structure(leader, follower)
            p, T = self.p, self.p.T
            nb = 3 + leader + follower
            lbx = np.concatenate([np.full(T, p.a_min), np.zeros((nb - 1) * T)])
            ubx = np.concatenate([np.full(T, p.a_max), np.full((nb - 1) * T, np.inf)])
            if self.backend == HIGHSPY:
                self._solvers[key] = HighspyLP(
                    A,
                    c,
                    lbx,
                    ubx,
                    dict(p.lp_solver_options.get(HIGHSPY, {})),
                    p.lp_warm_start,
                    dict(p.lp_crash_options),
                    p.lp_warm_max_change,
                    slice(4 * T, A.shape[0]),  # the hinge and gap rows: metres of the scene
                )
            else:
                options = {k: v for k, v in p.lp_solver_options.items() if k != HIGHSPY}
                self._solvers[key] = CasadiLP(
                    f"decision_lp_{int(leader)}{int(follower)}", self.backend, A, c, lbx, ubx, options
                )
        return self._solvers[key]

    def row_bounds(
        self, ego: EgoLongState, scene: LaneScene, leader: bool, follower: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Row bounds ``lba <= A z <= uba`` of one call, and the free responses ``c_v``, ``c_s`` (s0 = 0)."""
        p, T = self.p, self.p.T
        k0 = p.first_constrained_step
        cv = ego.v * self._cv_v0 + ego.a * self._cv_a0
        cs = ego.v * self._cs_v0 + ego.a * self._cs_a0
        e1 = np.zeros(T)
        e1[0] = ego.a / p.T_s
        lba = [cv / p.v_ref - 1.0, 1.0 - cv / p.v_ref, -e1, e1]
        uba = [np.full(T, np.inf)] * 4
        gap_lb: list[np.ndarray] = []
        gap_ub: list[np.ndarray] = []
        if leader:
            lead = _horizon(scene.leader_pos, T) - ego.s - scene.leader_length  # rear bumper
            lba.append(_void(p.d0 - lead[1:] + p.t_h * cv + cs, -np.inf))
            uba.append(np.full(T, np.inf))
            gap_lb.append(np.full(T - k0 + 1, -np.inf))
            gap_ub.append(_void(lead[k0:] - p.ds_min - cs[k0 - 1 :], np.inf))
        if follower:
            fol = _horizon(scene.follower_pos, T) - ego.s
            v_f = _horizon(follower_speed_of(scene, p.T_s), T)
            lba.append(_void(p.d0 + p.t_h * v_f[1:] + p.b + fol[1:] - cs, -np.inf))
            uba.append(np.full(T, np.inf))
            gap_lb.append(_void(fol[k0:] + p.b + p.ds_min - cs[k0 - 1 :], -np.inf))
            gap_ub.append(np.full(T - k0 + 1, np.inf))
        return np.concatenate(lba + gap_lb), np.concatenate(uba + gap_ub), cv, cs

    def crash_basis(
        self, ego: EgoLongState, leader: bool, follower: bool, lba: np.ndarray, uba: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """A simplex starting basis, ``(col_status, row_status)``, at the plan that holds one acceleration
        over the horizon: the current one, or, where that would break a hard gap (``ds``, ``ds_f >=
        ds_min``), the nearest one that keeps it, bound by the first gap row it meets; within
        ``[a_min, a_max]``. Each slack sits at its kink (``e_v``, ``e_j``, ``m`` basic on their binding
        row; ``m`` nonbasic at 0 with its row basic while its hinge is idle); ``a`` is basic with its jerk
        rows binding (``a_k = a_{k-1}``; at k = 1 one jerk row and the binding gap row), or nonbasic at
        the bound it was clipped to. Nonsingular by construction (block triangular: the jerk and gap rows
        fix ``a``, then each slack's own row fixes it). The optimum usually changes the acceleration a
        few times, so the primal simplex reaches it in a few pivots from here instead of hundreds from
        the slack basis."""
        p, T = self.p, self.p.T
        A_a, gap_sum = self._crash_maps(leader, follower)
        nb = 3 + leader + follower
        n_gap = T - p.first_constrained_step + 1
        g0 = (4 + leader + follower) * T  # first gap row
        # the constant acceleration: a * gap_sum is each gap row's activity from a (ds_min rows bound it)
        a_c, bind = float(np.clip(ego.a, p.a_min, p.a_max)), None
        for i, upper in enumerate([True] * leader + [False] * follower):
            rows_i = slice(g0 + i * n_gap, g0 + (i + 1) * n_gap)
            limit = (uba if upper else lba)[rows_i] / gap_sum
            k = int(np.argmin(limit) if upper else np.argmax(limit))
            if (a_c > limit[k]) if upper else (a_c < limit[k]):
                a_c, bind = float(limit[k]), rows_i.start + k
                if upper:  # the leader's gap (safety) wins over the follower's when both bind
                    break
        at_min, at_max = a_c <= p.a_min, a_c >= p.a_max
        if at_min or at_max:
            a_c, bind = (p.a_min if at_min else p.a_max), None
        a = np.full(T, a_c)
        act = A_a @ a  # each row's activity from a alone (the slacks at 0)
        cols = np.full(nb * T, LOWER)
        rows = np.full(A_a.shape[0], BASIC)
        cols[:T] = UPPER if at_max else (LOWER if at_min else BASIC)
        # e_v (rows 0..2T): basic, binding on the side of v - v_ref
        cols[T : 2 * T] = BASIC
        low_binding = lba[:T] - act[:T] >= lba[T : 2 * T] - act[T : 2 * T]
        rows[:T][low_binding] = LOWER
        rows[T : 2 * T][~low_binding] = LOWER
        # e_j (rows 2T..4T): basic; both rows bind where a is basic, except the one at k = 1 that the
        # binding gap row replaces; else the larger one binds
        cols[2 * T : 3 * T] = BASIC
        r2, r3 = lba[2 * T : 3 * T] - act[2 * T : 3 * T], lba[3 * T : 4 * T] - act[3 * T : 4 * T]
        both = np.full(T, cols[0] == BASIC)
        if bind is not None:
            both[0] = False
            rows[bind] = UPPER if bind < g0 + leader * n_gap and leader else LOWER
        rows[2 * T : 3 * T][both | (r2 >= r3)] = LOWER
        rows[3 * T : 4 * T][both | (r3 > r2)] = LOWER
        # hinges m1, m2 (rows 4T.., one block each): basic on their row while the hinge is active
        for i in range(leader + follower):
            r = slice((4 + i) * T, (5 + i) * T)
            active = lba[r] - act[r] > 0.0
            cols[(3 + i) * T : (4 + i) * T][active] = BASIC
            rows[r][active] = LOWER
        return cols, rows

    def _crash_maps(self, leader: bool, follower: bool) -> tuple[np.ndarray, np.ndarray]:
        """Per lane shape (built once): the rows' coefficients of ``a`` (dense) and each gap row's
        activity per unit of a constant acceleration."""
        key = (leader, follower)
        if key not in self._crash:
            A, _ = self.structure(leader, follower)
            A_a = A[:, : self.p.T].toarray()
            n_gap = (self.p.T - self.p.first_constrained_step + 1) * (leader + follower)
            gap_sum = A_a[A_a.shape[0] - n_gap :].sum(axis=1)[: self.p.T - self.p.first_constrained_step + 1]
            self._crash[key] = (A_a, gap_sum)
        return self._crash[key]

    def solve(self, ego: EgoLongState, scene: LaneScene, current: bool) -> LanePlan:
        """Minimise the lane cost (relative coordinates, s0 = 0); J includes the fixed l = 0 term."""
        p, T = self.p, self.p.T
        leader = _present(scene.leader_pos)
        follower = (not current) and _present(scene.follower_pos)
        solver = self._solver(scene, current, leader, follower)
        lba, uba, cv, cs = self.row_bounds(ego, scene, leader, follower)
        if isinstance(solver, HighspyLP) and p.lp_crash_start:
            res = solver.solve(lba, uba, lambda: self.crash_basis(ego, leader, follower, lba, uba))
        else:
            res = solver.solve(lba, uba)
        self.n_solves += 1
        self.n_iterations += res.iterations
        if not res.ok or res.z is None or not np.all(np.isfinite(res.z)):
            return LanePlan(scene.lane, math.inf, math.nan, False, res.status)
        a = res.z[:T]
        traj = np.empty((T + 1, 4))
        traj[0] = (ego.s, ego.v, ego.a, ego.j)
        traj[1:, 0] = ego.s + cs + self.Ms @ a
        traj[1:, 1] = cv + self.Mv @ a
        traj[1:, 2] = a
        traj[1:, 3] = np.diff(traj[:, 2]) / p.T_s
        cost = res.objective + self._initial_cost(ego, scene, current)
        return LanePlan(scene.lane, cost, float(a[0]), True, res.status, traj)

    def _initial_cost(self, ego: EgoLongState, scene: LaneScene, current: bool) -> float:
        """The l = 0 term of the sum (fixed by the current state, outside the LP)."""
        x0 = ego.to_array()[None, :]
        v_f = follower_speed_of(scene, self.p.T_s)
        sub = LaneScene(
            lane=scene.lane,
            leader_pos=None if scene.leader_pos is None else np.asarray(scene.leader_pos, float)[:1],
            leader_length=scene.leader_length,
            follower_pos=None if scene.follower_pos is None else np.asarray(scene.follower_pos, float)[:1],
            follower_speed=None if v_f is None else v_f[:1],
            follower_length=scene.follower_length,
        )
        return lane_cost(x0, sub, self.p, current)


def _present(a: np.ndarray | None) -> bool:
    """A vehicle at some step of the horizon (not None, not all NaN)."""
    return a is not None and bool(np.any(np.isfinite(np.asarray(a, dtype=float))))


def _void(bound: np.ndarray, free: float) -> np.ndarray:
    """``bound`` with its NaN entries (steps without the vehicle) replaced by ``free`` (+-inf)."""
    return np.where(np.isnan(bound), free, bound)


def entry_steps(pos: np.ndarray | None, ids: np.ndarray | None, T: int) -> np.ndarray:
    """Boolean ``(T + 1,)``: the steps at which a vehicle becomes the envelope's (the first step of each
    run of steps with a vehicle and, with ``ids``, each step where another vehicle takes over)."""
    if pos is None:
        return np.zeros(T + 1, dtype=bool)
    here = np.isfinite(_horizon(pos, T))
    new = here & ~np.r_[False, here[:-1]]
    if ids is not None:
        vid = np.asarray(ids).reshape(-1)[: T + 1]
        new |= here & np.r_[False, vid[1:] != vid[:-1]]
    return new


def _horizon(a: np.ndarray, T: int) -> np.ndarray:
    a = np.asarray(a, dtype=float).reshape(-1)
    if a.size < T + 1:
        raise ValueError(f"decision: predictions need T + 1 = {T + 1} samples, got {a.size}")
    return a[: T + 1]


# ----------------------------------------------------------------------------- Algorithm 1


class LaneChangeDecision:
    """Algorithm 1 over the per-lane LPs. ``decide`` never raises on solver trouble; see :class:`Decision`."""

    def __init__(self, params: DecisionParams, road: Road) -> None:
        self.params = params
        self.road = road
        self.lp = LaneLP(params)
        self.n_fallbacks = 0

    def free_gaps(self, ego: EgoLongState, scene: LaneScene) -> tuple[np.ndarray, np.ndarray]:
        """The predicted gaps ``ds(l)`` to the leader and ``ds_f(l)`` to the follower envelope over
        ``l = 0..T`` with the ego going on at its current speed, ``s(l) = s + v l T_s`` (the paper's model,
        eq. s(k+1), with a = 0: the ego's free motion, before any decision); NaN where no vehicle is."""
        n = self.params.T + 1
        s = ego.s + ego.v * self.params.T_s * np.arange(n)
        lead = np.full(n, np.nan) if scene.leader_pos is None else _horizon(scene.leader_pos, self.params.T)
        foll = np.full(n, np.nan) if scene.follower_pos is None else _horizon(scene.follower_pos, self.params.T)
        return leader_gap(s, lead, scene.leader_length), follower_gap(s, foll, self.params.b)

    def admissible(self, ego: EgoLongState, scene: LaneScene | None) -> bool:
        """Target-lane safety condition (paper, Optimal Lane Selection): its leader and follower both
        farther than ``d_safe = 3b``.

        The paper checks the gaps once, now, "considering that the surrounding vehicles maintain a stable
        speed". With predicted envelopes the same check is made for every vehicle at the step it becomes
        the lane's leader or follower in the prediction (:func:`entry_steps`): now for a vehicle that is
        there now (the paper's check exactly), later for one predicted to change into the lane, each
        against the ego going on at its current speed (:meth:`free_gaps`), as the paper's constant-speed
        premise has it. How a gap evolves after that step is the lane LP's business: its hard constraints
        ``ds > 2b``, ``ds_f > 2b`` (paper, Constraints) over the whole horizon give ``J = +inf`` to a lane
        whose gaps the ego cannot keep."""
        if scene is None:
            return True
        ds, ds_f = self.free_gaps(ego, scene)
        lead_in = entry_steps(scene.leader_pos, scene.leader_id, self.params.T)
        foll_in = entry_steps(scene.follower_pos, scene.follower_id, self.params.T)
        return not (np.any(ds[lead_in] <= self.params.d_safe) or np.any(ds_f[foll_in] <= self.params.d_safe))

    def considered(self, ego: EgoLongState, scene: LaneScene) -> bool:
        """Whether the current lane's leader constrains the ego, so that a change is considered (paper,
        Lane-change Decision: "the distance to the lead vehicle in the current lane is less than
        reference following distance ds_ref").

        The leader enters the lane cost through ``m1(l) = max(0, (ds_d(l) - ds(l)) / ds_ref)`` at every
        step ``l`` of the horizon (paper, eq. "cost function in MLACC"), and ``ds_ref`` is the distance
        below which the paper takes it to constrain the ego. Over the horizon: the leader constrains the
        ego when its predicted gap ``ds(l)`` to the ego going on at its current speed (:meth:`free_gaps`)
        falls below ``ds_ref`` at some step ``l = 0..T``. At ``l = 0`` this is the paper's condition; a
        leader predicted to arrive later (a vehicle cutting in, a slower leader the ego closes in on)
        makes the ego consider a change now instead of trailing it until it is near."""
        if scene.leader_pos is None:
            return False
        ds, _ = self.free_gaps(ego, scene)
        return bool(np.any(ds < self.params.ds_ref))

    def _plan(self, ego: EgoLongState, scene: LaneScene, current: bool) -> LanePlan:
        try:
            return self.lp.solve(ego, scene, current)
        except Exception as exc:  # never raise out of the decision
            log.warning("decision LP for lane %d failed: %s", scene.lane, exc)
            return LanePlan(scene.lane, math.inf, math.nan, False, f"error: {exc}")

    def decide(self, ego: EgoLongState, current_lane: int, scenes: dict[int, LaneScene]) -> Decision:
        """Algorithm 1. ``scenes`` maps lane index -> :class:`LaneScene` (a lane without vehicles may be
        missing: it is then free). Returns a :class:`Decision`."""
        t0 = time.perf_counter()
        p = self.params
        plans: dict[int, LanePlan] = {}
        cur = scenes.get(current_lane) or LaneScene(lane=current_lane)
        plans[KEEP] = self._plan(ego, cur, current=True)
        considered = self.considered(ego, cur)
        need_neighbours = considered and plans[KEEP].cost > p.J_th
        if need_neighbours or p.evaluate_all_lanes:
            for l_sw in (RIGHT, LEFT):
                lane = current_lane + l_sw
                if not self.road.has_lane(lane):
                    continue
                scene = scenes.get(lane) or LaneScene(lane=lane)
                if not self.admissible(ego, scene):
                    continue
                plans[l_sw] = self._plan(ego, scene, current=False)
        costs = {k: (plans[k].cost if k in plans else math.inf) for k in (RIGHT, KEEP, LEFT)}
        l_sw = select_lane(costs[KEEP], costs[RIGHT], costs[LEFT], p) if need_neighbours else KEEP
        chosen = plans.get(l_sw)
        fallback = chosen is None or not chosen.feasible or not math.isfinite(chosen.u_d)
        reason = ""
        if fallback:
            self.n_fallbacks += 1
            l_sw, u_d = KEEP, p.a_min
            if not considered:
                reason = NOT_CONSIDERED
            elif not any(k in plans for k in (RIGHT, LEFT)):
                reason = NO_ADMISSIBLE_LANE
            else:
                reason = LP_INFEASIBLE
            log.info(
                "decision fallback (%s): no finite plan (statuses %s); keep lane, brake",
                reason,
                {k: v.status for k, v in plans.items()},
            )
        else:
            u_d = float(np.clip(chosen.u_d, p.a_min, p.a_max))
        return Decision(
            l_sw=l_sw,
            u_d=u_d,
            costs=costs,
            considered=considered,
            fallback=fallback,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            plans=plans,
            fallback_reason=reason,
        )
