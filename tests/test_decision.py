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
