"""The NMPC's real-time iteration (control.scheme=rti, controller/mpc/rti.py) against the converged solve."""

import dataclasses

import numpy as np
import pytest
from conftest import evaluate_params
from test_control import _preset

from controller.mpc.control import ControlParams, LaneChangeController, _x_at
from controller.mpc.vehicle import rk4_step

ROAD = evaluate_params("road")


@pytest.fixture(scope="module")
def vp():
    return evaluate_params("vehicle")


@pytest.fixture(scope="module")
def cp() -> ControlParams:
    return _preset("time_gap")  # the evaluation's preset, uncompiled


def _controllers(cp, vp):
    rti = LaneChangeController(dataclasses.replace(cp, scheme="rti"), vp, ROAD)
    conv = LaneChangeController(dataclasses.replace(cp, scheme="converged"), vp, ROAD)
    return rti, conv


def _leader(cp, k, v_l=23.0, gap0=60.0):
    t = np.arange(cp.T + 1) * cp.T_s
    return 5.0 + gap0 + v_l * (k * cp.T_s + t)


def test_rti_iterations_converge_to_the_converged_solution(cp, vp):
    """Repeated RTI steps on one fixed scene (same measurement, same leader, no shift in between: plain
    Gauss-Newton SQP iterations) reach the converged NLP's solution from the straight-ahead guess (one
    branch: the parameters below are the single-branch NLP's)."""
    rti, conv = _controllers(dataclasses.replace(cp, branches="single"), vp)
    X = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    y_ref, lead, U = float(ROAD.lane_center(2)), _leader(cp, 0), np.zeros(2)
    ref = conv.solve(X, y_ref, lead, 5.0, U)
    assert not ref.fallback and ref.scheme == "converged"
    n = cp.T + 1  # the NLP's parameters: y_ref, the leader per step (on, rear bumper), no follower
    par = np.concatenate([[y_ref], np.ones(n), lead - 5.0, np.zeros(n), np.zeros(n)])
    x0 = np.concatenate([X, U])
    b = rti._bounds
    w = rti._initial_guess(X, U)
    diffs = []
    for _ in range(8):
        rti.rti.prepare(w, par)
        step = rti.rti.feedback(x0, par, b["lbx"], b["ubx"], b["lbg"], b["ubg"])
        assert step.ok
        w = step.w
        diffs.append(np.abs(w[_x_at(0).stop : _x_at(0).stop + 2] - ref.inputs[0]).max())
    assert diffs[-1] < 1e-6 < diffs[0]  # from a plan that differs to the converged input
    assert step.residual < 1e-6 and abs(step.cost - ref.cost) < 1e-6 * abs(ref.cost)


@pytest.mark.parametrize("preset", ["time_gap", "paper"])
def test_rti_tracks_the_converged_input_in_closed_loop(vp, preset):
    """A lane change behind a slower leader on the RK4 plant driven by the RTI: at every step the RTI's
    input is close to the converged solve's on the very same state, and equal to it once settled."""
    cp = _preset(preset)
    rti, conv = _controllers(cp, vp)
    X = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    U = np.zeros(2)
    y_ref = float(ROAD.lane_center(2))
    diff = []
    for k in range(80):
        lead = _leader(cp, k)
        r = rti.solve(X, y_ref, lead, 5.0, U)
        c = conv.solve(X, y_ref, lead, 5.0, U)
        assert not r.fallback and not c.fallback
        assert r.scheme == ("converged" if k == 0 else "rti")  # nothing to shift at the first step
        diff.append(np.abs([r.a - c.a, r.delta - c.delta]))
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, cp.T_s)
    diff = np.array(diff)
    assert rti.n_rti_steps == 79 and rti.n_rti_fallbacks == 0
    assert diff[:, 0].max() < 0.05 and np.degrees(diff[:, 1].max()) < 0.05  # m/s^2, deg
    assert diff[-20:].max() < 1e-4
    assert abs(X[1] - y_ref) < 0.2  # the lane change was made


class _BadQP:
    """A stand-in for the RTI's QP solver: ``"fail"`` reports failure, ``"wild"`` reports success with a
    step far off the linearisation (the constraint residual then grows)."""

    def __init__(self, qp, mode):
        self.qp, self.mode = qp, mode

    def __call__(self, **kw):
        sol = self.qp(**kw)
        if self.mode == "wild":
            sol = dict(sol, x=sol["x"] + 3.0)
        return sol

    def stats(self):
        return {"success": self.mode != "fail", "return_status": self.mode, "iter_count": 1}


@pytest.mark.parametrize("mode", ["fail", "wild"])
def test_bad_rti_step_falls_back_to_the_converged_solve(cp, vp, mode):
    # one branch: the QP replaced below is the one-branch NLP's (without a contingency the branched
    # controller solves every step with that NLP; its own RTI: tests/test_branches.py)
    rti, conv = _controllers(dataclasses.replace(cp, branches="single"), vp)
    X = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    U = np.zeros(2)
    y_ref = float(ROAD.lane_center(1))
    for k in range(3):
        r = rti.solve(X, y_ref, _leader(cp, k), 5.0, U)
        c = conv.solve(X, y_ref, _leader(cp, k), 5.0, U)
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, cp.T_s)
    assert r.scheme == "rti" and rti.n_rti_fallbacks == 0
    rti.rti.qp = _BadQP(rti.rti.qp, mode)
    r = rti.solve(X, y_ref, _leader(cp, 3), 5.0, U)
    c = conv.solve(X, y_ref, _leader(cp, 3), 5.0, U)
    assert r.scheme == "converged" and not r.fallback
    assert rti.n_rti_fallbacks == 1 and rti.n_fallbacks == 0
    assert abs(r.a - c.a) < 1e-6 and abs(r.delta - c.delta) < 1e-8


def test_scheme_is_checked(cp):
    with pytest.raises(ValueError, match="scheme"):
        dataclasses.replace(cp, scheme="fast")
    with pytest.raises(ValueError, match="rti_max_residual"):
        dataclasses.replace(cp, rti_max_residual=0.0)


def test_leader_appearing_and_leaving_relinearises(cp, vp):
    """The constraints' Jacobian depends on whether there is a leader (not on where it is): when one
    appears or leaves between preparation and feedback, the feedback linearises again, and the step
    stays close to the converged one (one branch, whose RTI counts the linearisations)."""
    rti, conv = _controllers(dataclasses.replace(cp, branches="single"), vp)
    X = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    U = np.zeros(2)
    y_ref = float(ROAD.lane_center(1))
    for k, present in enumerate([True, True, True, False, False, True, True]):
        lead = _leader(cp, k, gap0=50.0) if present else None
        r = rti.solve(X, y_ref, lead, 5.0, U)
        c = conv.solve(X, y_ref, lead, 5.0, U)
        assert not r.fallback and abs(r.a - c.a) < 0.05 and abs(r.delta - c.delta) < 1e-3
        U = np.array([r.a, r.delta])
        X = rk4_step(vp, X, U, cp.T_s)
    assert rti.rti.n_relinearised == 2 and rti.n_rti_steps == 6 and rti.n_rti_fallbacks == 0
