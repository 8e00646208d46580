"""Lane-change decision MPC (paper, Lane-change Decision, Table I, Algorithm 1)."""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, evaluate_params

import controller.mpc.lp as lp
from controller.mpc.decision import (
    Decision,
    DecisionParams,
    EgoLongState,
    LaneChangeDecision,
    LaneScene,
    lane_constraints_met,
    lane_cost,
    point_mass_rollout,
    select_lane,
)

S0, V0 = 500.0, 25.0
ROAD = evaluate_params("road")


@pytest.fixture(scope="module")
def params() -> DecisionParams:
    return evaluate_params("decision")


@pytest.fixture(scope="module")
def decider(params) -> LaneChangeDecision:
    return LaneChangeDecision(params, ROAD)


def t_axis(params):
    return np.arange(params.T + 1) * params.T_s


def leader(params, lane, gap, v, length=5.0):
    """A constant-speed leader whose rear bumper is ``gap`` ahead of the ego's front bumper."""
    return LaneScene(lane, leader_pos=S0 + gap + length + v * t_axis(params), leader_length=length)


def with_follower(params, scene, gap, v):
    scene.follower_pos = S0 - params.b - gap + v * t_axis(params)
    scene.follower_speed = np.full(params.T + 1, v)
    return scene


def ego():
    return EgoLongState(s=S0, v=V0, a=0.0, j=0.0)


def check_plans(decision: Decision, scenes, params):
    """The LP optimum equals the paper's cost recomputed from its own trajectory (exact reformulation)."""
    for l_sw, plan in decision.plans.items():
        if not plan.feasible:
            continue
        scene = scenes.get(plan.lane, LaneScene(plan.lane))
        assert plan.cost == pytest.approx(lane_cost(plan.trajectory, scene, params, l_sw == 0), abs=1e-7)
        assert lane_constraints_met(plan.trajectory, scene, params, l_sw == 0)


def test_slow_leader_free_left_changes_left(decider, params):
    scenes = {0: leader(params, 0, 30.0, 20.0)}
    d = decider.decide(ego(), 0, scenes)
    assert d.considered and d.l_sw == 1 and not d.fallback
    assert d.costs[-1] == math.inf and d.costs[1] < d.costs[0] / (1 + params.k_p)
    check_plans(d, scenes, params)


def test_car_close_behind_in_left_lane_keeps(decider, params):
    scenes = {0: leader(params, 0, 30.0, 20.0), 1: with_follower(params, LaneScene(1), 10.0, 25.0)}
    d = decider.decide(ego(), 0, scenes)
    assert d.l_sw == 0 and d.costs[1] == math.inf and not d.fallback


@pytest.mark.parametrize("slow_side", [-1, 1])
def test_both_sides_free_picks_the_cheaper(decider, params, slow_side):
    # a slower leader on one side makes that side dearer; the other side is free
    scenes = {1: leader(params, 1, 30.0, 20.0), 1 + slow_side: leader(params, 1 + slow_side, 25.0, 22.0)}
    d = decider.decide(ego(), 1, scenes)
    assert math.isfinite(d.costs[-1]) and math.isfinite(d.costs[1]) and d.costs[-1] != d.costs[1]
    assert d.l_sw == -slow_side
    assert d.l_sw == select_lane(d.costs[0], d.costs[-1], d.costs[1], params)
    check_plans(d, scenes, params)


def test_algorithm_1_branches(params):
    assert select_lane(0.2, 0.0, 0.0, params) == 0  # J_c <= J_th keeps
    assert select_lane(0.5, 0.3, 0.3, params) == -1  # tie: right (J_r <= J_l)
    assert select_lane(0.5, 0.4, 0.3, params) == 1
    assert select_lane(0.5, 0.46, 0.47, params) == 0  # (1 + k_p) J > J_c: not worth it
    assert select_lane(math.inf, math.inf, 0.3, params) == 1
    assert select_lane(math.inf, math.inf, math.inf, params) == 0


def test_far_leader_not_considered(decider, params):
    scenes = {1: leader(params, 1, 80.0, 20.0)}
    d = decider.decide(ego(), 1, scenes)
    assert not d.considered and d.l_sw == 0 and set(d.plans) == {0}


def test_near_leader_everywhere_is_safe(decider, params):
    scenes = {lane: with_follower(params, leader(params, lane, 6.0, 15.0), 6.0, 25.0) for lane in range(3)}
    n0 = decider.n_fallbacks
    d = decider.decide(ego(), 1, scenes)
    assert d.l_sw == 0 and d.fallback and decider.n_fallbacks == n0 + 1
    assert math.isfinite(d.u_d) and params.a_min <= d.u_d <= params.a_max
    assert d.costs == {-1: math.inf, 0: math.inf, 1: math.inf}


def test_infeasible_lane_costs_inf(decider, params):
    # 10.5 m behind a 15 m/s leader at 30 m/s: the gap falls below 2b before braking can act
    plan = decider.lp.solve(EgoLongState(S0, 30.0), leader(params, 1, 10.5, 15.0), current=True)
    assert plan.cost == math.inf and not plan.feasible


def test_lp_cost_matches_numpy_with_follower_and_jerk(decider, params):
    scene = with_follower(params, leader(params, 2, 35.0, 24.0), 20.0, 27.0)
    state = EgoLongState(S0, V0, a=1.0, j=2.0)
    plan = decider.lp.solve(state, scene, current=False)
    assert plan.feasible
    np.testing.assert_allclose(plan.trajectory[0], [S0, V0, 1.0, 2.0])
    assert plan.cost == pytest.approx(lane_cost(plan.trajectory, scene, params, False), abs=1e-7)
    # a perturbed feasible plan is never cheaper (it is an optimum)
    a = plan.trajectory[1:, 2].copy()
    a[5:10] += 0.05
    other = point_mass_rollout(state.to_array(), a, params.T_s)
    if lane_constraints_met(other, scene, params, False):
        assert lane_cost(other, scene, params, False) >= plan.cost - 1e-9


def _sequence(params, n=12):
    """A short closed-loop-like sequence: the same scene moved on by T_s per call."""
    for k in range(n):
        dt = k * params.T_s
        sc = with_follower(params, leader(params, 2, 35.0 + dt, 24.0), 20.0, 27.0)
        sc.leader_pos = sc.leader_pos + 24.0 * dt
        sc.follower_pos = sc.follower_pos + 27.0 * dt
        yield EgoLongState(S0 + V0 * dt, V0, a=0.3 * math.sin(k)), sc


@pytest.mark.parametrize("warm_start", [True, False])
def test_highspy_matches_casadi_highs(params, warm_start):
    """The warm-started highspy path and the cold casadi.conic path solve the same LP."""
    pytest.importorskip("highspy")
    hp = LaneChangeDecision(dataclasses.replace(params, lp_solver="highspy", lp_warm_start=warm_start), ROAD)
    ref = LaneChangeDecision(dataclasses.replace(params, lp_solver="highs"), ROAD)
    assert hp.lp.backend == "highspy" and ref.lp.backend == "highs"
    for state, scene in _sequence(params):
        for current in (True, False):
            a, b = hp.lp.solve(state, scene, current), ref.lp.solve(state, scene, current)
            assert a.feasible and b.feasible
            assert a.cost == pytest.approx(b.cost, abs=1e-9)
            assert a.cost == pytest.approx(lane_cost(a.trajectory, scene, params, current), abs=1e-7)
            assert lane_constraints_met(a.trajectory, scene, params, current)
    if warm_start:  # the warm restarts need far fewer simplex iterations than the cold solves
        assert hp.lp.n_iterations < ref.lp.n_iterations / 2
    # an infeasible lane, then a feasible one again from the same slot
    bad = hp.lp.solve(EgoLongState(S0, 30.0), leader(params, 2, 10.5, 15.0), current=True)
    assert bad.cost == math.inf and not bad.feasible
    state, scene = next(_sequence(params, 1))
    assert hp.lp.solve(state, scene, True).cost == pytest.approx(
        ref.lp.solve(state, scene, True).cost, abs=1e-9
    )


def test_missing_highspy_falls_back_to_casadi(params, monkeypatch):
    monkeypatch.setattr(lp, "highspy", None)
    d = LaneChangeDecision(dataclasses.replace(params, lp_solver="highspy"), ROAD)
    assert d.lp.backend == params.lp_fallback_solver
    scenes = {0: leader(params, 0, 30.0, 20.0)}
    out = d.decide(ego(), 0, scenes)
    assert out.l_sw == 1 and not out.fallback
    check_plans(out, scenes, params)


def test_highs_prints_nothing():
    """Neither LP back-end writes to the console, HiGHS's banner included (printed once per process, so
    in a fresh one)."""
    pytest.importorskip("highspy")
    code = (
        "import sys; sys.path.insert(0, 'tests'); from conftest import evaluate_params\n"
        "from controller.mpc.decision import EgoLongState, LaneChangeDecision, LaneScene\n"
        "import dataclasses, numpy as np\n"
        "for solver in ('highspy', 'highs'):\n"
        "    p = dataclasses.replace(evaluate_params('decision'), lp_solver=solver)\n"
        "    t = np.arange(p.T + 1) * p.T_s\n"
        "    d = LaneChangeDecision(p, evaluate_params('road')).decide(EgoLongState(0.0, 25.0), 0,\n"
        "                                             {0: LaneScene(0, leader_pos=35.0 + 20.0 * t)})\n"
        "    assert d.l_sw == 1 and not d.fallback, d\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout == "" and "HiGHS" not in res.stderr, (res.stdout, res.stderr)


def delayed(params, lane, gap, v, arrive_k, vid=7, length=5.0):
    """A leader whose rear bumper is ``gap`` ahead of the ego's (going on at V0) from step ``arrive_k`` on,
    absent before (a predicted cut-in: its footprint reaches the lane at that step)."""
    scene = leader(params, lane, gap, v, length)
    scene.leader_pos[:arrive_k] = np.nan
    scene.leader_id = np.where(np.arange(params.T + 1) < arrive_k, -1, vid)
    return scene


def step0_considered(params):
    """The gate on the leader's gap now only (``leader_pos[0]``), as a reading that ignores the horizon."""

    def considered(ego_state, scene):
        if scene.leader_pos is None or not np.isfinite(scene.leader_pos[0]):
            return False
        return bool(scene.leader_pos[0] - scene.leader_length - ego_state.s < params.ds_ref)

    return considered


def test_a_leader_predicted_to_cut_in_2_s_ahead_makes_the_ego_consider_a_change_now(params):
    decider = LaneChangeDecision(params, ROAD)
    # absent at k < 20 (2 s), then 15 m ahead at the ego's speed: the ego's lane is blocked from 2 s on
    scenes = {1: delayed(params, 1, 15.0, V0, arrive_k=20)}
    d = decider.decide(ego(), 1, scenes)
    assert d.considered and d.costs[0] > params.J_th
    assert {-1, 1} <= set(d.plans) and d.l_sw != 0 and not d.fallback
    check_plans(d, scenes, params)
    # the same scene under the step-0 gate: never considered, the ego trails the cut-in
    old = LaneChangeDecision(params, ROAD)
    old.considered = step0_considered(params)
    assert not old.decide(ego(), 1, scenes).considered


def test_the_gate_now_is_the_papers_and_a_closing_leader_counts_within_the_horizon(decider, params):
    near = decider.decide(ego(), 1, {1: leader(params, 1, 30.0, V0)})  # within ds_ref now: considered
    assert near.considered
    far = decider.decide(ego(), 1, {1: leader(params, 1, 80.0, V0)})  # beyond ds_ref all along: not
    assert not far.considered and set(far.plans) == {0}
    # 80 m ahead but 10 m/s slower: 30 m ahead of the ego going on at V0 after 5 s
    assert decider.decide(ego(), 1, {1: leader(params, 1, 80.0, V0 - 10.0)}).considered


def test_a_vehicle_predicted_to_enter_the_target_lane_beside_the_ego_makes_it_inadmissible(decider, params):
    # 5 m beside the ego's free motion from k = 20 on (below d_safe), absent before: the step-0 check
    # saw an empty lane; the check where it enters does not
    scene = delayed(params, 2, 5.0, V0, arrive_k=20)
    assert not np.isfinite(scene.leader_pos[0]) and not decider.admissible(ego(), scene)
    scene.leader_pos[:20] = S0 + 60.0 + 5.0 + V0 * t_axis(params)[:20]  # another car, far ahead, before it
    scene.leader_id = np.where(np.arange(params.T + 1) < 20, 3, 7)
    assert not decider.admissible(ego(), scene)
    assert decider.admissible(ego(), delayed(params, 2, 20.0, V0, arrive_k=20))  # 20 m > d_safe
    follower = with_follower(params, LaneScene(2), 20.0, V0)  # 20 m behind now: the paper's check passes
    assert decider.admissible(ego(), follower)
    follower.follower_pos[:10] = np.nan  # the same follower entering at k = 10: still 20 m behind
    assert decider.admissible(ego(), follower)
    assert not decider.admissible(ego(), with_follower(params, LaneScene(2), 10.0, V0))


def test_the_fallback_says_why(params):
    decider = LaneChangeDecision(params, ROAD)
    # a car cutting in 5 m ahead at 1 s: braking cannot open 2b by then; the neighbours are free
    scenes = {1: delayed(params, 1, 5.0, V0, arrive_k=10)}
    assert not decider.lp.solve(ego(), scenes[1], current=True).feasible
    d = decider.decide(ego(), 1, scenes)
    assert d.considered and not d.fallback and d.fallback_reason == "" and d.l_sw != 0
    old = LaneChangeDecision(params, ROAD)
    old.considered = step0_considered(params)  # the step-0 gate never looks at the neighbours
    d = old.decide(ego(), 1, scenes)
    assert d.fallback and d.fallback_reason == "not_considered" and set(d.plans) == {0}
    # near leaders everywhere: no neighbour meets d_safe
    near = {ln: with_follower(params, leader(params, ln, 6.0, 15.0), 6.0, 25.0) for ln in range(3)}
    d = decider.decide(ego(), 1, near)
    assert d.fallback and d.fallback_reason == "no_admissible_lane"
    # neighbours admissible now (16 m > d_safe) but 20 m/s slower: no braking keeps 2b
    fast = EgoLongState(S0, 30.0)
    blocked = {
        1: leader(params, 1, 10.5, 15.0),
        0: leader(params, 0, 16.0, 10.0),
        2: leader(params, 2, 16.0, 10.0),
    }
    d = decider.decide(fast, 1, blocked)
    assert d.fallback and d.fallback_reason == "lp_infeasible" and {-1, 1} <= set(d.plans)
    assert not any(plan.feasible for plan in d.plans.values())
