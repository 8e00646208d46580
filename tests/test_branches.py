"""Low-probability modes as contingencies (control.branches=contingency): the branched NMPC's shared prefix
and its separation, the contingency's weight on the first input, the single plan where the branches
coincide, the RTI with branches, the lanes' nominal and contingency envelopes and the decision's expected
costs; hand-built envelopes, in-process."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import evaluate_params
from test_control import _preset
from test_lanes import ROAD, T, forecast

from controller.loop.lanes import branch_envelopes, mode_weights
from controller.mpc.control import Contingency, ControlParams, LaneChangeController
from controller.mpc.decision import Branch, EgoLongState, LaneChangeDecision, LaneScene
from controller.mpc.vehicle import State, rk4_step

EGO_LANE = 1
Y_EGO = float(ROAD.lane_center(EGO_LANE))


@pytest.fixture(scope="module")
def vp():
    return evaluate_params("vehicle")


def _t(cp: ControlParams) -> np.ndarray:
    return np.arange(cp.T + 1) * cp.T_s


def _cut_in(cp: ControlParams, arrive_s: float, gap: float, v: float) -> np.ndarray:
    """A vehicle in the neighbour lane predicted, in one mode, to lead the ego's lane from ``arrive_s`` on:
    its front bumper (5 m long, ``gap`` m ahead of the ego's front bumper now, at ``v`` m/s), NaN before."""
    t = _t(cp)
    return np.where(t >= arrive_s, 5.0 + gap + v * t, np.nan)


def _far_leader(cp: ControlParams) -> np.ndarray:
    """The ego lane's real leader: 64 m ahead, at the ego's 25 m/s."""
    return 5.0 + 64.0 + 25.0 * _t(cp)


X0 = np.array([0.0, Y_EGO, 0.0, 25.0, 0.0, 0.0])


def _branched(preset: str, vp, **kw) -> LaneChangeController:
    return LaneChangeController(dataclasses.replace(_preset(preset), branches="contingency", **kw), vp, ROAD)


def test_branches_share_their_first_inputs_and_separate_after(vp):
    ctrl = _branched("time_gap", vp)
    cp, n = ctrl.params, ctrl.params.n_shared
    lead = _far_leader(cp)
    cont = np.fmin(lead, _cut_in(cp, 1.5, 25.0, 22.0))
    r = ctrl.solve(X0, Y_EGO, lead, 5.0, (0.0, 0.0), contingency=Contingency(cont, p=0.15))
    assert not r.fallback and r.branch_inputs.shape == (2, cp.T, 2)
    u, x = r.branch_inputs, r.branch_trajectories
    assert np.abs(u[0, :n] - u[1, :n]).max() < 1e-6  # non-anticipativity: the first n_shared inputs
    assert np.abs(x[0, : n + 1] - x[1, : n + 1]).max() < 1e-6  # hence the states up to X_n_shared
    # after the prefix the contingency branch brakes for the cut-in, the nominal one does not
    after = slice(n, n + 10)  # the first second after the prefix
    assert u[1, after, 0].mean() < u[0, after, 0].mean() - 2.0
    assert x[1, -1, State.x] < x[0, -1, State.x] - 10.0
    np.testing.assert_array_equal(r.inputs, u[0])  # the result's plan is the nominal branch's
    assert r.p_c == 0.15


def _a_hard(cp: ControlParams, cut: np.ndarray, b: float) -> float:
    """The mildest constant acceleration (0.05 m/s^2 grid) from 25 m/s that keeps the hard gap 2b to the
    cut-in's rear bumper at every step it leads (the decision's hard bound, paper, Constraints)."""
    t = _t(cp)
    for a in np.arange(0.0, cp.a_min - 1e-9, -0.05):
        v = np.maximum(25.0 + a * t, 0.0)
        s = np.concatenate([[0.0], np.cumsum(v[:-1] * cp.T_s)])
        gap = cut - 5.0 - s
        if np.all(np.isnan(gap) | (gap >= 2 * b)):
            return float(a)
    return cp.a_min


def test_an_unlikely_cut_in_brakes_no_harder_than_the_hard_gap_needs_a_likely_one_does(vp):
    """control=paper (the hinge at d_safe = 3b, near the hard gap 2b): a cut-in mode 30 m ahead at 15 m/s
    from 2.5 s on needs a constant -2.6 m/s^2 to keep 2b; with p = 0.15 the first input brakes less than
    that, with p = 0.9 at least that, as the single plan taking the mode as certain does."""
    ctrl = _branched("paper", vp)
    single = LaneChangeController(ctrl.single.params, vp, ROAD)
    cp = ctrl.params
    lead, cut = _far_leader(cp), _cut_in(cp, 2.5, 30.0, 15.0)
    cont = np.fmin(lead, cut)
    a_hard = _a_hard(cp, cut, vp.b)
    assert a_hard == pytest.approx(-2.6)
    a = {}
    for p in (0.15, 0.9):
        ctrl.reset()
        r = ctrl.solve(X0, Y_EGO, lead, 5.0, (0.0, 0.0), contingency=Contingency(cont, p=p))
        assert not r.fallback
        a[p] = r.a
    certain = single.solve(X0, Y_EGO, cont, 5.0, (0.0, 0.0)).a
    assert a[0.15] > a_hard + 1.0  # measured: -1.04 m/s^2
    assert a[0.9] <= a_hard and a[0.9] == pytest.approx(certain, abs=0.3)  # measured: -2.70, -2.86


def test_coinciding_branches_are_the_single_plan(vp):
    """With the contingency's envelope the nominal's, the doubled NLP (any weight) gives the one-branch
    NLP's solution; without a contingency the step is solved by the one-branch NLP itself."""
    ctrl = _branched("paper", vp)
    single = LaneChangeController(ctrl.single.params, vp, ROAD)
    cp = ctrl.params
    lead = 5.0 + 30.0 + 22.0 * _t(cp)
    y_ref = float(ROAD.lane_center(2))
    ref = single.solve(X0, y_ref, lead, 5.0, (0.0, 0.0))
    same = ctrl.solve(X0, y_ref, lead, 5.0, (0.0, 0.0))
    np.testing.assert_array_equal(same.inputs, ref.inputs)
    assert same.branch_inputs is None and ctrl.n_solves == 1 and ctrl.single.n_solves == 1
    ctrl.reset()
    doubled = ctrl.solve(X0, y_ref, lead, 5.0, (0.0, 0.0), contingency=Contingency(lead, p=0.3))
    assert doubled.branch_inputs is not None
    np.testing.assert_allclose(doubled.branch_inputs[0], ref.inputs, atol=1e-5)
    np.testing.assert_allclose(doubled.branch_inputs[1], ref.inputs, atol=1e-5)


def test_rti_with_branches_tracks_the_converged_solve(vp):
    """Closed loop on the RK4 plant with a p = 0.3 cut-in mode: the RTI's input (the doubled stages'
    QP) stays close to the converged branched solve's on the very same state."""
    cp = dataclasses.replace(_preset("time_gap"), branches="contingency")
    rti = LaneChangeController(dataclasses.replace(cp, scheme="rti"), vp, ROAD)
    conv = LaneChangeController(cp, vp, ROAD)
    X, U = X0.copy(), np.zeros(2)
    diffs = []
    for k in range(5):
        shift = 25.0 * k * cp.T_s
        lead = _far_leader(cp) + shift
        cont = np.fmin(lead, _cut_in(cp, 2.0, 40.0, 22.0) + 22.0 * k * cp.T_s)
        c = Contingency(cont, p=0.3)
        r = rti.solve(X, Y_EGO, lead, 5.0, U, contingency=c)
        ref = conv.solve(X, Y_EGO, lead, 5.0, U, contingency=c)
        assert not (r.fallback or ref.fallback)
        if k > 0:
            assert r.scheme == "rti"
            diffs.append(abs(r.a - ref.a))
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, cp.T_s)
    assert rti.n_rti_steps == 4 and max(diffs) < 0.05  # m/s^2


def test_nominal_and_contingency_envelopes_and_their_probability():
    """A car in the left lane keeping it (p = 0.85) or cutting into the ego's (p = 0.15), another ahead
    in the ego's lane with one mode: the nominal envelope is the keeping mode's, the contingency's has
    the cut-in, p_c is the cut-in's probability; with a second such car, nearer and arriving later, both
    make the envelope differ: p_c = 1 - (1 - q_1)(1 - q_2)."""
    k = np.arange(T + 1)
    left = float(ROAD.lane_center(2))

    def two_modes(vid, lon0, rate=0.1):
        keep = forecast(vid, left, lon0 + 2.0 * k)
        cut = forecast(vid, left - rate * k, lon0 + 2.0 * k)
        paths = np.concatenate([keep.paths, cut.paths])
        return dataclasses.replace(keep, paths=paths, margin=np.zeros_like(paths))

    ahead = forecast(3, Y_EGO, 80.0 + 2.5 * k)
    probs = np.array([0.85, 0.15, 0.0, 0.0, 0.0, 0.0])
    w = mode_weights(probs[:2], "modes", 0.1)
    np.testing.assert_allclose(w, [0.85, 0.15])
    br = branch_envelopes([two_modes(1, 30.0), ahead], [w, np.ones(1)], 0.0, [1, 2], ROAD, 0.0, 0.1, T + 1)
    np.testing.assert_array_equal(br.nominal[EGO_LANE].leader_id, np.full(T + 1, 3))
    assert (br.contingency[EGO_LANE].leader_id == 1).any()
    assert br.differing([EGO_LANE]) == {1} and br.p_c([EGO_LANE]) == pytest.approx(0.15)
    assert br.p_c([2]) == 0.0  # the left lane's leader is the car in either mode
    two = branch_envelopes(
        [two_modes(1, 30.0), two_modes(2, 20.0, rate=0.04)],
        [w, np.array([0.7, 0.3])],
        0.0,
        [1],
        ROAD,
        0.0,
        0.1,
        T + 1,
    )
    assert two.p_c([EGO_LANE]) == pytest.approx(1.0 - 0.85 * 0.7)


def test_the_decision_ranks_lanes_by_expected_cost():
    params = evaluate_params("decision")
    dec = LaneChangeDecision(params, ROAD)
    t = np.arange(params.T + 1) * params.T_s
    ego = EgoLongState(s=0.0, v=25.0)
    slow = LaneScene(1, leader_pos=5.0 + 30.0 + 20.0 * t, leader_length=5.0)  # the ego's lane
    free = LaneScene(2)
    cut = LaneScene(2, leader_pos=np.where(t >= 1.0, 5.0 + 20.0 + 20.0 * t, np.nan), leader_length=5.0)
    nominal = dec.decide(ego, EGO_LANE, {1: slow, 2: free})
    j_nom = dec.lp.solve(ego, free, current=False).cost
    j_cut = dec.lp.solve(ego, cut, current=False).cost
    assert math.isfinite(j_cut) and j_cut > j_nom
    d = dec.decide(ego, EGO_LANE, {1: slow, 2: free}, {2: Branch(cut, 0.2)})
    assert d.costs[1] == pytest.approx(0.8 * j_nom + 0.2 * j_cut)
    assert d.costs[0] == nominal.costs[0]  # the ego's lane has no contingency
    # a contingency the ego cannot keep the hard gap to makes the lane inadmissible (J = inf)
    wall = LaneScene(2, leader_pos=np.where(t >= 0.5, 5.0 + 8.0 + 20.0 * t, np.nan), leader_length=5.0)
    assert dec.decide(ego, EGO_LANE, {1: slow, 2: free}, {2: Branch(wall, 0.15)}).costs[1] == math.inf
