"""The decision's LPs on independent scenes: the crash basis (LaneLP.crash_basis) keeps the exact optimum."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import evaluate_params

from controller.mpc.decision import (
    EgoLongState,
    LaneChangeDecision,
    LaneScene,
    lane_constraints_met,
    lane_cost,
)

ROAD = evaluate_params("road")


def random_scenes(rng, params, s0):
    """Leaders in the three lanes and, mostly, followers: gaps from tight (some lanes infeasible) to free."""
    t = np.arange(params.T + 1) * params.T_s
    scenes = {}
    for lane in range(3):
        gap_l, v_l = rng.uniform(12.0, 90.0), rng.uniform(18.0, 30.0)
        sc = LaneScene(lane, leader_pos=s0 + gap_l + 5.0 + v_l * t + 0.25 * rng.uniform(-1, 1) * t**2)
        if rng.random() < 0.8:
            gap_f, v_f = rng.uniform(12.0, 60.0), rng.uniform(18.0, 30.0)
            sc.follower_pos = s0 - params.b - gap_f + v_f * t
            sc.follower_speed = np.full(params.T + 1, v_f)
        scenes[lane] = sc
    return scenes


@pytest.fixture(scope="module")
def params():
    pytest.importorskip("highspy")
    return dataclasses.replace(evaluate_params("decision"), evaluate_all_lanes=True)


def test_crash_basis_costs_equal_warm_and_casadi_on_random_scenes(params):
    assert params.lp_crash_start and params.lp_solver == "highspy"  # the evaluation's default
    crash = LaneChangeDecision(dataclasses.replace(params, lp_warm_start=False), ROAD)  # every solve crashes
    warm = LaneChangeDecision(dataclasses.replace(params, lp_crash_start=False), ROAD)  # previous basis
    cold = LaneChangeDecision(dataclasses.replace(params, lp_crash_start=False, lp_warm_start=False), ROAD)
    ref = LaneChangeDecision(dataclasses.replace(params, lp_solver="highs"), ROAD)  # casadi.conic, cold
    rng = np.random.default_rng(7)
    n_feasible = n_infeasible = 0
    for _ in range(40):
        ego = EgoLongState(s=1000.0, v=rng.uniform(20.0, 30.0), a=rng.uniform(-1.5, 1.5), j=0.0)
        scenes = random_scenes(rng, params, ego.s)
        out = [d.decide(ego, 1, scenes) for d in (crash, warm, cold, ref)]
        for l_sw in (-1, 0, 1):
            costs = [o.costs[l_sw] for o in out]
            if math.isinf(costs[3]):
                assert all(math.isinf(c) for c in costs)
                n_infeasible += 1
                continue
            n_feasible += 1
            assert costs[:3] == pytest.approx([costs[3]] * 3, abs=1e-9)
            plan, scene = out[0].plans[l_sw], scenes[1 + l_sw]
            assert plan.cost == pytest.approx(lane_cost(plan.trajectory, scene, params, l_sw == 0), abs=1e-7)
            assert lane_constraints_met(plan.trajectory, scene, params, l_sw == 0)
        c = out[3].costs
        if not math.isclose(c[-1], c[1], abs_tol=1e-7):  # (equal neighbours: a tie that rounding decides)
            assert [o.l_sw for o in out[:3]] == [out[3].l_sw] * 3
    assert n_feasible > 60 and n_infeasible > 0  # both kinds of lanes were met
    n_crash = sum(s.n_crash for s in crash.lp._solvers.values())
    assert n_crash == crash.lp.n_solves  # every crash basis was a valid basis
    # far fewer simplex iterations than from the slack basis, and than from an unrelated scene's basis
    assert crash.lp.n_iterations < cold.lp.n_iterations / 5
    assert crash.lp.n_iterations < warm.lp.n_iterations / 2


def test_warm_start_kept_in_closed_loop_crash_after_a_jump(params):
    """A scene moving on by 0.1 s keeps the previous basis (a few dual simplex iterations); a jump of the
    scene (a new leader far off) starts from the crash basis; the optimum is the same either way."""
    dec = LaneChangeDecision(params, ROAD)
    ref = LaneChangeDecision(dataclasses.replace(params, lp_solver="highs"), ROAD)
    t = np.arange(params.T + 1) * params.T_s
    slot = None
    for k in range(12):
        dt = k * params.T_s
        lead = 30.0 if k < 10 else 70.0  # the leader changes at k = 10
        ego = EgoLongState(s=500.0 + 25.0 * dt, v=25.0)
        scene = LaneScene(1, leader_pos=500.0 + lead + 5.0 + 23.0 * (dt + t))
        a, b = dec.decide(ego, 1, {1: scene}), ref.decide(ego, 1, {1: scene})
        assert a.costs[0] == pytest.approx(b.costs[0], abs=1e-9)
        slot = dec.lp._solvers[(1, True, True, False)]
        assert slot.n_crash == (1 if k < 10 else 2)  # the first solve and the jump only
