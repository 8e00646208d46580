"""Benchmark of the decision LP and the control NMPC (not a pytest test: run ``python tests/bench/bench_mpc.py
[--solves 250] [--baseline-solves 8]``).

Recorded-like scenarios: randomised leaders/followers in three lanes for the decision (every lane
solved, ``evaluate_all_lanes``), as closed-loop-like sequences (the headline ``decision_ms_*``: the
scenes move on 0.1 s per call, so warm starts are realistic) and as independent draws
(``decision_iid_*``); the previous cold casadi.conic HiGHS solver runs side by side on the same inputs
(``*_casadi_highs_*``); and a closed-loop lane-change sequence on the RK4 plant for the control
(so its warm starts are realistic); the real-time iteration (``control.scheme=rti``) on such a sequence
with the converged solve of the same problems beside it (``control_rti_*``, ``control_converged_*``,
``rti_*``: timings and suboptimality); the branched NMPC (``control.branches=contingency``) beside the
single plan on a sequence with cut-in modes (``control_branches_*``, ``control_single_*``, its RTI
``control_branches_rti_*``) and the decision with a contingency per lane (``decision_branches_*``).
Also times a plain CasADi Opti + IPOPT transcription of the control problem for a few solves. The LAST
line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from controller.mpc.control import Contingency, ControlParams, LaneChangeController  # noqa: E402
from controller.mpc.decision import Branch, EgoLongState, LaneChangeDecision, LaneScene  # noqa: E402
from controller.mpc.vehicle import VehicleParams, casadi_rk4, rk4_step  # noqa: E402
from tests.conftest import evaluate_params  # noqa: E402


def load(name: str):
    """``cfg.<name>`` of the default evaluation, instantiated (``"decision"``, ``"control"``, ``"road"``, ...)."""
    return evaluate_params(name)


def random_scenes(rng: np.random.Generator, T: int, T_s: float, s0: float) -> dict[int, LaneScene]:
    t = np.arange(T + 1) * T_s
    scenes = {}
    for lane in range(3):
        gap_l = rng.uniform(12.0, 49.0) if lane == 1 else rng.uniform(16.0, 90.0)
        v_l = rng.uniform(18.0, 30.0)
        sc = LaneScene(lane, leader_pos=s0 + gap_l + 5.0 + v_l * t + 0.5 * rng.uniform(-0.5, 0.5) * t**2)
        if rng.random() < 0.8:
            gap_f, v_f = rng.uniform(16.0, 60.0), rng.uniform(18.0, 30.0)
            sc.follower_pos = s0 - 5.0 - gap_f + v_f * t
            sc.follower_speed = np.full(T + 1, v_f)
        scenes[lane] = sc
    return scenes


class DecisionSequence:
    """Closed-loop-like decision inputs: every ``reset`` calls a fresh :func:`random_scenes`, in between
    the scenes move on by ``T_s`` (each prediction shifted by one step, extrapolated at its end and
    revised by a small random acceleration, as a re-run predictor would) and the ego follows the
    decision's ``u_d`` on the paper's point mass."""

    def __init__(
        self, rng: np.random.Generator, T: int, T_s: float, reset: int = 40, revision_std: float = 0.05
    ) -> None:
        self.rng, self.T, self.T_s, self.reset, self.revision_std = rng, T, T_s, reset, revision_std
        self.t = np.arange(T + 1) * T_s
        self.k = 0
        self.ego = EgoLongState(s=1000.0, v=25.0)
        self.scenes: dict[int, LaneScene] = {}

    def _shift(self, x: np.ndarray) -> np.ndarray:
        end = x[-1] + (x[-1] - x[-2])
        return np.append(x[1:], end) + 0.5 * self.rng.normal(0.0, self.revision_std) * self.t**2

    def next(self, u_d: float) -> tuple[EgoLongState, dict[int, LaneScene]]:
        rng, Ts = self.rng, self.T_s
        if self.k % self.reset == 0:
            self.ego = EgoLongState(s=1000.0, v=rng.uniform(20.0, 30.0), a=rng.uniform(-1, 1), j=0.0)
            self.scenes = random_scenes(rng, self.T, Ts, self.ego.s)
        else:
            e = self.ego
            self.ego = EgoLongState(s=e.s + e.v * Ts, v=e.v + e.a * Ts, a=u_d, j=(u_d - e.a) / Ts)
            for sc in self.scenes.values():
                sc.leader_pos = self._shift(sc.leader_pos)
                if sc.follower_pos is not None:
                    sc.follower_pos = self._shift(sc.follower_pos)
                    sc.follower_speed = np.gradient(sc.follower_pos, Ts)
        self.k += 1
        return self.ego, {lane: dataclasses.replace(sc) for lane, sc in self.scenes.items()}


def bench_decision(n: int, rng: np.random.Generator, closed_loop: bool) -> dict:
    """Decision timings on ``n`` calls (after 5 warm-up calls), all deciders on the same inputs.

    ``dec``: every lane solved (``evaluate_all_lanes``, the headline figure); ``lazy``: Algorithm 1's
    lanes only; ``ref``: every lane solved by the previous solver, cold casadi.conic HiGHS, for comparison;
    ``prev`` (``*_no_crash_*``): ``dec`` without the crash basis (the previous basis or the slack basis
    only), the same-run baseline of the cold start. ``*_cpu_ms_*``: process CPU time (less sensitive to
    other jobs on a shared machine than the wall-clock ``*_ms_*``).
    ``closed_loop``: :class:`DecisionSequence` inputs (warm starts as in the closed loop), else
    independent :func:`random_scenes` per call (warm starts from an unrelated LP).
    """
    params = dataclasses.replace(load("decision"), evaluate_all_lanes=True)
    dec = LaneChangeDecision(params, load("road"))
    lazy = LaneChangeDecision(load("decision"), load("road"))
    ref = LaneChangeDecision(dataclasses.replace(params, lp_solver="highs"), load("road"))
    prev = LaneChangeDecision(dataclasses.replace(params, lp_crash_start=False), load("road"))
    seq = DecisionSequence(rng, params.T, params.T_s)
    times, times_lazy, times_ref, n_lanes = [], [], [], []
    times_prev, cpu, cpu_prev = [], [], []
    u_d, max_cost_diff = 0.0, 0.0
    for i in range(n + 5):
        if closed_loop:
            ego, scenes = seq.next(u_d)
        else:
            ego = EgoLongState(s=1000.0, v=rng.uniform(20.0, 30.0), a=rng.uniform(-1, 1), j=0.0)
            scenes = random_scenes(rng, params.T, params.T_s, ego.s)
        c0 = time.process_time()
        d = dec.decide(ego, 1, scenes)
        c1 = time.process_time()
        dp = prev.decide(ego, 1, scenes)
        c2 = time.process_time()
        dl = lazy.decide(ego, 1, scenes)
        dr = ref.decide(ego, 1, scenes)
        u_d = d.u_d
        for l_sw, c in d.costs.items():
            if math.isfinite(c) or math.isfinite(dr.costs[l_sw]):
                max_cost_diff = max(max_cost_diff, abs(c - dr.costs[l_sw]))
        if i >= 5:
            times.append(d.solve_ms)
            times_lazy.append(dl.solve_ms)
            times_ref.append(dr.solve_ms)
            times_prev.append(dp.solve_ms)
            cpu.append((c1 - c0) * 1e3)
            cpu_prev.append((c2 - c1) * 1e3)
            n_lanes.append(len(d.plans))
    tag = "" if closed_loop else "_iid"
    out = {
        f"decision{tag}_ms_median": float(np.median(times)),
        f"decision{tag}_ms_p99": float(np.percentile(times, 99)),
        f"decision{tag}_lanes_solved_mean": float(np.mean(n_lanes)),
        f"decision{tag}_algorithm1_ms_median": float(np.median(times_lazy)),
        f"decision{tag}_algorithm1_ms_p99": float(np.percentile(times_lazy, 99)),
        f"decision{tag}_lp_iterations_mean": dec.lp.n_iterations / max(dec.lp.n_solves, 1),
        f"decision{tag}_casadi_highs_ms_median": float(np.median(times_ref)),
        f"decision{tag}_casadi_highs_ms_p99": float(np.percentile(times_ref, 99)),
        f"decision{tag}_casadi_highs_lp_iterations_mean": ref.lp.n_iterations / max(ref.lp.n_solves, 1),
        f"decision{tag}_max_cost_diff_vs_casadi": max_cost_diff,
        f"decision{tag}_cpu_ms_median": float(np.median(cpu)),
        f"decision{tag}_no_crash_ms_median": float(np.median(times_prev)),
        f"decision{tag}_no_crash_ms_p99": float(np.percentile(times_prev, 99)),
        f"decision{tag}_no_crash_cpu_ms_median": float(np.median(cpu_prev)),
        f"decision{tag}_no_crash_lp_iterations_mean": prev.lp.n_iterations / max(prev.lp.n_solves, 1),
        f"decision{tag}_crash_starts": sum(getattr(s, "n_crash", 0) for s in dec.lp._solvers.values()),
        f"decision{tag}_fallbacks": dec.n_fallbacks,
        f"decision{tag}_n_solves": len(times),
    }
    if closed_loop:
        out["decision_solver"] = dec.lp.backend
    return out


def closed_loop_inputs(n: int, T: int, T_s: float, rng: np.random.Generator):
    """Yields (y_ref, leader_pos) for a lane-change sequence: a new target lane every 4 s."""
    road = load("road")
    t = np.arange(T + 1) * T_s
    lanes = [1, 2, 1, 0, 1]
    lead_x, lead_v = 45.0, 24.0
    for k in range(n):
        lane = lanes[(k // 40) % len(lanes)]
        if k % 40 == 0:
            lead_x, lead_v = 25.0 * k * T_s + rng.uniform(25.0, 60.0), rng.uniform(19.0, 28.0)
        lead_x += lead_v * T_s
        yield float(road.lane_center(lane)), lead_x + 5.0 + lead_v * t


def bench_control(n: int, rng: np.random.Generator) -> dict:
    vp: VehicleParams = load("vehicle")
    cp: ControlParams = load("control")
    road = load("road")
    t0 = time.perf_counter()
    ctrl = LaneChangeController(cp, vp, road)
    build_s = time.perf_counter() - t0
    X = np.array([0.0, road.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    U = np.zeros(2)
    times, iters = [], []
    for k, (y_ref, lead) in enumerate(closed_loop_inputs(n + 1, cp.T, cp.T_s, rng)):
        lead = lead + 0.0
        if lead[0] - 5.0 - X[0] < 20.0:  # keep the scenario physical: the leader moves away if overtaken
            lead = lead + (25.0 - (lead[0] - 5.0 - X[0]))
        r = ctrl.solve(X, y_ref, lead, 5.0, U)
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, cp.T_s)
        if k > 0:
            times.append(r.solve_ms)
            iters.append(r.iterations)
    return {
        "control_ms_median": float(np.median(times)),
        "control_ms_p99": float(np.percentile(times, 99)),
        "control_ms_max": float(np.max(times)),
        "control_iters_median": float(np.median(iters)),
        "n_solves": len(times),
        "control_fallbacks": ctrl.n_fallbacks,
        "control_retries": ctrl.n_retries,
        "solver": ctrl.solver_name,
        "control_build_s": build_s,
    }


def bench_rti(n: int, rng: np.random.Generator) -> dict:
    """``scheme=rti`` against ``scheme=converged`` on the same closed-loop sequence: the plant follows the
    RTI controller's input and, at every step, the converged controller solves the very same problem
    (state, previous input, target lane, leader), warm-started along that trajectory. Timings of both, and
    RTI's suboptimality: the relative cost gap (f(w_rti) - f(w*)) / f(w*) and the input difference."""
    vp: VehicleParams = load("vehicle")
    base: ControlParams = load("control")
    road = load("road")
    rti = LaneChangeController(dataclasses.replace(base, scheme="rti"), vp, road)
    conv = LaneChangeController(dataclasses.replace(base, scheme="converged"), vp, road)
    X = np.array([0.0, road.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    U = np.zeros(2)
    t_rti, t_feedback, t_conv, gaps, da, ddelta, iters = [], [], [], [], [], [], []
    cpu_rti, cpu_conv, t_rti_steps = [], [], []
    for k, (y_ref, lead) in enumerate(closed_loop_inputs(n + 1, base.T, base.T_s, rng)):
        if lead[0] - 5.0 - X[0] < 20.0:  # as bench_control: the leader moves away if overtaken
            lead = lead + (25.0 - (lead[0] - 5.0 - X[0]))
        c0 = time.process_time()
        r = rti.solve(X, y_ref, lead, 5.0, U)
        c1 = time.process_time()
        c = conv.solve(X, y_ref, lead, 5.0, U)
        c2 = time.process_time()
        if k > 0:  # the first RTI call is a converged solve (nothing to shift yet)
            cpu_rti.append((c1 - c0) * 1e3)
            cpu_conv.append((c2 - c1) * 1e3)
            t_rti.append(r.solve_ms)
            t_feedback.append(r.solve_ms - r.prepare_ms)
            t_conv.append(c.solve_ms)
            if r.scheme == "rti":
                t_rti_steps.append(r.solve_ms)
            if r.scheme == "rti" and not c.fallback:
                gaps.append((r.cost - c.cost) / max(abs(c.cost), 1e-9))
                da.append(abs(r.a - c.a))
                ddelta.append(abs(r.delta - c.delta))
                iters.append(r.iterations)
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, base.T_s)
    return {
        "control_rti_ms_median": float(np.median(t_rti)),
        "control_rti_ms_p99": float(np.percentile(t_rti, 99)),
        "control_rti_feedback_ms_median": float(np.median(t_feedback)),
        "control_rti_feedback_ms_p99": float(np.percentile(t_feedback, 99)),
        "control_converged_ms_median": float(np.median(t_conv)),
        "control_converged_ms_p99": float(np.percentile(t_conv, 99)),
        "control_rti_accepted_ms_p99": float(np.percentile(t_rti_steps, 99)),
        "control_rti_cpu_ms_median": float(np.median(cpu_rti)),
        "control_converged_cpu_ms_median": float(np.median(cpu_conv)),
        "converged_over_rti_median": float(np.median(t_conv) / np.median(t_rti)),
        "converged_over_rti_cpu_median": float(np.median(cpu_conv) / np.median(cpu_rti)),
        "rti_max_input_diff": float(max(max(da), max(ddelta))),
        "rti_max_accel_diff_mps2": float(max(da)),
        "rti_max_steer_diff_deg": float(np.degrees(max(ddelta))),
        "rti_cost_gap_median": float(np.median(gaps)),
        "rti_cost_gap_max": float(np.max(gaps)),
        "rti_qp_iters_median": float(np.median(iters)),
        "rti_fallbacks_to_converged": rti.n_rti_fallbacks,
        "rti_control_fallbacks": rti.n_fallbacks,
        "converged_control_fallbacks": conv.n_fallbacks,
        "rti_n_steps": len(t_rti),
        "rti_solver": rti.solver_name,
    }


def contingency_of(k: int, lead: np.ndarray, X: np.ndarray, T_s: float, rng: np.random.Generator, cut: dict):
    """The contingency of step ``k`` of :func:`closed_loop_inputs`: in every other 40-step segment (the
    first one first) a car of
    the neighbour lane has a cut-in mode (probability 0.15, 0.3 or 0.6, arriving 1.5-3 s ahead, 20-40 m
    ahead of the ego when drawn, 20-24 m/s), the other segments have none (``None``: the branches coincide)."""
    if k % 40 == 0:
        cut.clear()
        if (k // 40) % 2 == 0:
            cut.update(
                p=float(rng.choice([0.15, 0.3, 0.6])),
                arrive=rng.uniform(1.5, 3.0) + k * T_s,
                x=X[0] + rng.uniform(20.0, 40.0) + 5.0,
                v=rng.uniform(20.0, 24.0),
                k0=k,
            )
    if not cut:
        return None
    t = (k + np.arange(len(lead))) * T_s
    x = cut["x"] + cut["v"] * (t - cut["k0"] * T_s)
    return Contingency(np.fmin(lead, np.where(t >= cut["arrive"], x, np.nan)), p=cut["p"])


def bench_branches(n: int, rng: np.random.Generator) -> dict:
    """``control.branches=contingency`` against ``single`` on the same closed-loop sequence
    (:func:`closed_loop_inputs` with :func:`contingency_of`'s cut-in modes): the plant follows the branched
    converged controller; at every step ``single`` solves the very same problem with the contingency
    envelope as its only one (the plan taking every credible mode as certain), and the branched RTI the
    same branched problem. ``*_branched_steps_*``: the steps with a contingency (the doubled NLP); the
    others are the single plan, solved by the one-branch NLP."""
    vp: VehicleParams = load("vehicle")
    base = dataclasses.replace(load("control"), branches="contingency")
    road = load("road")
    t0 = time.perf_counter()
    br = LaneChangeController(base, vp, road)
    build_s = time.perf_counter() - t0
    rti = LaneChangeController(dataclasses.replace(base, scheme="rti"), vp, road)
    single = LaneChangeController(dataclasses.replace(base, branches="single"), vp, road)
    X, U = np.array([0.0, road.lane_center(1), 0.0, 25.0, 0.0, 0.0]), np.zeros(2)
    t_br, t_br2, t_rti, t_rti2, t_fb2, t_single, t_single2, da, a_br, a_single = ([] for _ in range(10))
    cut: dict = {}
    for k, (y_ref, lead) in enumerate(closed_loop_inputs(n + 1, base.T, base.T_s, rng)):
        if lead[0] - 5.0 - X[0] < 20.0:  # as bench_control: the leader moves away if overtaken
            lead = lead + (25.0 - (lead[0] - 5.0 - X[0]))
        c = contingency_of(k, lead, X, base.T_s, rng, cut)
        r = br.solve(X, y_ref, lead, 5.0, U, contingency=c)
        q = rti.solve(X, y_ref, lead, 5.0, U, contingency=c)
        s = single.solve(X, y_ref, lead if c is None else c.leader_pos, 5.0, U)
        if k > 0:
            t_br.append(r.solve_ms)
            t_rti.append(q.solve_ms)
            t_single.append(s.solve_ms)
            if c is not None:
                t_br2.append(r.solve_ms)
                t_single2.append(s.solve_ms)
                a_br.append(r.a)
                a_single.append(s.a)
                if q.scheme == "rti":
                    t_rti2.append(q.solve_ms)
                    t_fb2.append(q.solve_ms - q.prepare_ms)
                    da.append(abs(q.a - r.a))
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, base.T_s)
    return {
        "control_branches_ms_median": float(np.median(t_br)),
        "control_branches_ms_p99": float(np.percentile(t_br, 99)),
        "control_branches_branched_steps_ms_median": float(np.median(t_br2)),
        "control_branches_branched_steps_ms_p99": float(np.percentile(t_br2, 99)),
        "control_single_same_steps_ms_median": float(np.median(t_single2)),
        "control_single_same_steps_ms_p99": float(np.percentile(t_single2, 99)),
        "control_single_ms_median": float(np.median(t_single)),
        "branched_over_single_median": float(np.median(t_br2) / np.median(t_single2)),
        "control_branches_rti_ms_median": float(np.median(t_rti)),
        "control_branches_rti_branched_steps_ms_median": float(np.median(t_rti2)),
        "control_branches_rti_branched_steps_ms_p99": float(np.percentile(t_rti2, 99)),
        "control_branches_rti_feedback_ms_median": float(np.median(t_fb2)),
        "branches_rti_max_accel_diff_mps2": float(max(da)),
        "branches_rti_steps": len(t_rti2),
        "branches_rti_fallbacks_to_converged": rti.n_rti_fallbacks,
        "branches_first_accel_mean_mps2": float(np.mean(a_br)),
        "single_first_accel_mean_mps2": float(np.mean(a_single)),
        "branches_n_branched_steps": len(t_br2),
        "branches_n_steps": len(t_br),
        "branches_control_fallbacks": br.n_fallbacks,
        "single_control_fallbacks": single.n_fallbacks,
        "control_branches_build_s": build_s,
    }


def bench_decision_branches(n: int, rng: np.random.Generator) -> dict:
    """The decision with a contingency per lane (two LPs per lane, every lane solved) against the same
    decision on the nominal scenes alone (one LP per lane), on :class:`DecisionSequence` inputs; each
    lane's contingency: its leader 8-20 m nearer from 1-3 s on (a cut-in mode), p = 0.2."""
    params = dataclasses.replace(load("decision"), evaluate_all_lanes=True)
    one = LaneChangeDecision(params, load("road"))
    two = LaneChangeDecision(params, load("road"))
    seq = DecisionSequence(rng, params.T, params.T_s)
    t = np.arange(params.T + 1) * params.T_s
    nearer = {lane: (rng.uniform(8.0, 20.0), rng.uniform(1.0, 3.0)) for lane in range(3)}
    t_one, t_two, u_d = [], [], 0.0
    for i in range(n + 5):
        ego, scenes = seq.next(u_d)
        if i % 40 == 0:
            nearer = {lane: (rng.uniform(8.0, 20.0), rng.uniform(1.0, 3.0)) for lane in range(3)}
        branches = {}
        for lane, sc in scenes.items():
            d, t_in = nearer[lane]
            cut = np.where(t >= t_in, sc.leader_pos - d, np.nan)
            branches[lane] = Branch(dataclasses.replace(sc, leader_pos=np.fmin(sc.leader_pos, cut)), 0.2)
        a = one.decide(ego, 1, scenes)
        b = two.decide(ego, 1, scenes, branches)
        u_d = a.u_d
        if i >= 5:
            t_one.append(a.solve_ms)
            t_two.append(b.solve_ms)
    return {
        "decision_branches_ms_median": float(np.median(t_two)),
        "decision_branches_ms_p99": float(np.percentile(t_two, 99)),
        "decision_nominal_only_ms_median": float(np.median(t_one)),
        "decision_branches_over_one_median": float(np.median(t_two) / np.median(t_one)),
    }


def opti_ipopt_baseline(n: int, rng: np.random.Generator) -> dict:
    """A plain Opti + IPOPT transcription of the same control problem (MX, no structure, no codegen)."""
    vp: VehicleParams = load("vehicle")
    p: ControlParams = load("control")
    road = load("road")
    T = p.T
    F = casadi_rk4(vp, p.T_s)
    opti = ca.Opti()
    X = opti.variable(6, T + 1)
    U = opti.variable(2, T)
    S = opti.variable(T)
    Sig = opti.variable(T)
    X0, Uprev, yref, lead = opti.parameter(6), opti.parameter(2), opti.parameter(), opti.parameter(T + 1)
    J = 0
    for k in range(T):
        up = Uprev if k == 0 else U[:, k - 1]
        J += (
            p.lambda_delta * U[1, k] ** 2
            + p.lambda_a * U[0, k] ** 2
            + p.lambda_ddelta * (U[1, k] - up[1]) ** 2
            + p.lambda_da * (U[0, k] - up[0]) ** 2
            + p.lambda_l * S[k]
            + p.w_v_soft * Sig[k]
            + p.lambda_v * (X[3, k + 1] - p.v_ref) ** 2
            + p.lambda_y * (X[1, k + 1] - yref) ** 2
        )
        opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k]))
        opti.subject_to(S[k] >= p.d_safe + p.t_h * X[3, k + 1] - (lead[k + 1] - X[0, k + 1]))  # d_des - d_l
        opti.subject_to(opti.bounded(p.v_min, X[3, k + 1] + Sig[k], ca.inf))
        opti.subject_to(X[3, k + 1] - Sig[k] <= p.v_max)
    opti.subject_to(X[:, 0] == X0)
    opti.subject_to(opti.bounded(p.a_min, U[0, :], p.a_max))
    opti.subject_to(opti.bounded(p.delta_min, U[1, :], p.delta_max))
    opti.subject_to(opti.bounded(road.y_min, X[1, 1:], road.y_max))
    opti.subject_to(S >= 0)
    opti.subject_to(Sig >= 0)
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
    x = np.array([0.0, road.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    u = np.zeros(2)
    times = []
    sol = None
    opti.set_initial(
        X,
        np.vstack(
            [
                x[0] + x[3] * p.T_s * np.arange(T + 1),
                np.full(T + 1, x[1]),
                np.zeros(T + 1),
                np.full(T + 1, x[3]),
                np.zeros(T + 1),
                np.zeros(T + 1),
            ]
        ),
    )
    for k, (y_ref, lp) in enumerate(closed_loop_inputs(n + 1, T, p.T_s, rng)):
        opti.set_value(X0, x)
        opti.set_value(Uprev, u)
        opti.set_value(yref, y_ref)
        opti.set_value(lead, lp - 5.0)
        if sol is not None:
            opti.set_initial(sol.value_variables())
        t0 = time.perf_counter()
        sol = opti.solve_limited()
        if k > 0:
            times.append((time.perf_counter() - t0) * 1e3)
        u = np.array([sol.value(U[0, 0]), sol.value(U[1, 0])])
        x = rk4_step(vp, x, u, p.T_s)
    return {"baseline_opti_ipopt_ms_median": float(np.median(times)), "baseline_n_solves": len(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solves", type=int, default=250, help="decision / control / RTI solves timed")
    ap.add_argument("--baseline-solves", type=int, default=8, help="Opti + IPOPT solves timed")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rng = np.random.default_rng(0)
    out = {}
    out.update(bench_decision(args.solves, rng, closed_loop=True))
    out.update(bench_decision(args.solves, np.random.default_rng(2), closed_loop=False))
    out.update(bench_control(args.solves, np.random.default_rng(1)))
    out.update(bench_rti(args.solves, np.random.default_rng(1)))
    out.update(bench_branches(args.solves, np.random.default_rng(3)))
    out.update(bench_decision_branches(args.solves, np.random.default_rng(4)))
    out.update(opti_ipopt_baseline(args.baseline_solves, np.random.default_rng(1)))
    out["baseline_over_control_median"] = out["baseline_opti_ipopt_ms_median"] / out["control_ms_median"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
