"""Lane-change NMPC (paper, Lane-change Control, Table III, Constraints), closed loop on the RK4 plant."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import compose_config, evaluate_params
from hydra.utils import instantiate

from controller.mpc.control import ControlParams, LaneChangeController
from controller.mpc.vehicle import VehicleParams, rk4_step

ROAD = evaluate_params("road")


@pytest.fixture(scope="module")
def vp() -> VehicleParams:
    return evaluate_params("vehicle")


def _preset(name: str) -> ControlParams:
    """conf/control/<name>.yaml, uncompiled so the tests never wait for a C compile (the closed loop uses
    the cached .so)."""
    import controller.experiment.config  # noqa: F401 - the config's resolvers

    return dataclasses.replace(
        instantiate(compose_config("evaluate", [f"control={name}"]).control), codegen=False
    )


@pytest.fixture(scope="module")
def cp() -> ControlParams:
    return _preset("paper")  # the paper's NMPC, Table III


@pytest.fixture()
def ctrl(cp, vp) -> LaneChangeController:
    return LaneChangeController(cp, vp, ROAD)


def run(ctrl, vp, X, y_ref, n, leader=None):
    U = np.zeros(2)
    log = []
    for k in range(n):
        lead = None if leader is None else leader(k)
        r = ctrl.solve(X, y_ref, lead, 5.0, U)
        U = np.array([r.a, r.delta])
        log.append((X.copy(), U.copy(), r))
        X = rk4_step(vp, X, U, ctrl.params.T_s)
    return X, log


def test_lane_change_settles(ctrl, vp, cp):
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    y_ref = float(ROAD.lane_center(2))
    _, log = run(ctrl, vp, X0, y_ref, 60)
    ys = np.array([x[1] for x, _, _ in log])
    err = np.abs(ys - y_ref)
    inside = err < 0.2
    first = int(np.argmax(inside))
    assert inside[first:].all() and first * cp.T_s < 6.0
    for x, u, r in log:
        assert not r.fallback
        assert cp.a_min - 1e-9 <= u[0] <= cp.a_max + 1e-9
        assert cp.delta_min - 1e-9 <= u[1] <= cp.delta_max + 1e-9
        assert ROAD.y_min <= x[1] <= ROAD.y_max
        assert cp.v_min - 1e-6 <= x[3] <= cp.v_max + 1e-6
        assert np.all(r.trajectory[:, 1] >= ROAD.y_min - 1e-6) and np.all(
            r.trajectory[:, 1] <= ROAD.y_max + 1e-6
        )
    assert ctrl.n_fallbacks == 0


def test_slower_leader_kept_beyond_d_safe(ctrl, vp, cp):
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    t = np.arange(cp.T + 1) * cp.T_s
    v_l, gap0 = 22.0, 40.0
    leader = lambda k: 5.0 + gap0 + v_l * (k * cp.T_s + t)  # noqa: E731
    _, log = run(ctrl, vp, X0, float(ROAD.lane_center(1)), 40, leader)
    for _, _, r in log:
        assert not r.fallback
        assert r.leader_gap.min() >= cp.d_safe - 1e-3


def test_time_gap_hinge_follows_at_d0_plus_t_h_u(vp):
    """control=time_gap: behind a steady leader the NMPC settles at the decision's desired gap
    d0 + t_h u (Table I), not at the constant d_safe = 3b of control=paper."""
    tg, paper = _preset("time_gap"), _preset("paper")
    assert evaluate_params("control") == dataclasses.replace(tg, codegen=True)  # the evaluation's default
    assert (tg.d_safe, tg.t_h) == (5.0, 1.5) and (paper.d_safe, paper.t_h) == (15.0, 0.0)
    ctrl = LaneChangeController(tg, vp, ROAD)
    v_l = 24.0
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 26.0, 0.0, 0.0])
    t = np.arange(tg.T + 1) * tg.T_s
    leader = lambda k: 5.0 + 70.0 + v_l * (k * tg.T_s + t)  # noqa: E731 - a slower leader 70 m ahead
    X, log = run(ctrl, vp, X0, float(ROAD.lane_center(1)), 300, leader)
    gap = log[-1][2].leader_gap[0]
    desired = tg.d_safe + tg.t_h * X[3]  # 41 m at 24 m/s
    assert not any(r.fallback for _, _, r in log)
    assert abs(X[3] - v_l) < 0.1  # following, at the leader's speed
    # the hinge is soft (lambda_l per metre against the speed term): it settles a little inside d_des
    assert desired - 4.0 < gap < desired + 1.0 and gap > 2 * paper.d_safe


def test_slow_leader_below_v_min_stays_feasible(ctrl, vp, cp):
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 21.0, 0.0, 0.0])
    t = np.arange(cp.T + 1) * cp.T_s
    r = ctrl.solve(X0, float(ROAD.lane_center(1)), 5.0 + 20.0 + 15.0 * t, 5.0, (0.0, 0.0))
    assert not r.fallback and math.isfinite(r.a)


class _Broken:
    def __init__(self, mode):
        self.mode = mode

    def __call__(self, **kw):
        if self.mode == "raise":
            raise RuntimeError("forced solver failure")
        return {"x": np.full(kw["x0"].shape, np.nan), "lam_g": np.zeros(kw["lbg"].shape), "f": np.nan}

    def stats(self):
        return {"success": True, "return_status": "forced"}


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_fallback_on_solver_failure(ctrl, cp, mode):
    ctrl.solver = _Broken(mode)
    X = np.array([0.0, -4.5, 0.01, 25.0, 0.0, 0.0])
    r = ctrl.solve(X, -1.6, None, 5.0, (0.0, 0.0))
    assert r.fallback and ctrl.n_fallbacks == 1
    assert math.isfinite(r.a) and math.isfinite(r.delta)
    assert cp.a_min <= r.a <= 0.0 and cp.delta_min <= r.delta <= cp.delta_max
    assert r.delta < 0  # steers back to the current lane's center (y = -4.8) and unwinds the yaw
    r = ctrl.solve(X * np.nan, -1.6, None, 5.0, (0.0, 0.0))
    assert r.fallback and ctrl.n_fallbacks == 2 and math.isfinite(r.a) and math.isfinite(r.delta)


def test_a_leader_given_per_step_leaves_the_hinge_idle_where_it_is_missing(ctrl, vp, cp):
    """A leader predicted only from step 20 on (a cut-in): the same plan as that leader far away before."""
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 25.0, 0.0, 0.0])
    t = np.arange(cp.T + 1) * cp.T_s
    lead = 5.0 + 18.0 + 20.0 * t
    gappy, far = lead.copy(), lead.copy()
    gappy[:20], far[:20] = np.nan, 1e4
    a = ctrl.solve(X0, float(ROAD.lane_center(1)), gappy, 5.0, (0.0, 0.0))
    ctrl.reset()
    b = ctrl.solve(X0, float(ROAD.lane_center(1)), far, 5.0, (0.0, 0.0))
    assert not a.fallback and not b.fallback
    np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-4)
    assert np.isinf(a.leader_gap[:20]).all() and np.isfinite(a.leader_gap[20:]).all()
    ctrl.reset()
    free = ctrl.solve(X0, float(ROAD.lane_center(1)), None, 5.0, (0.0, 0.0))
    assert a.a < free.a - 0.5  # the arriving leader brakes the plan


def test_the_rear_hinge_keeps_the_target_lanes_follower_behind(vp):
    """control=time_gap during a lane change, a faster follower 20 m behind in the target lane: with the
    rear hinge the NMPC speeds up and plans a larger gap to it than the paper's NMPC, which ignores it."""
    tg = _preset("time_gap")
    assert tg.lambda_r > 0 and tg.rear_abort_gap == 10.0  # 2b
    paper = dataclasses.replace(tg, lambda_r=0.0)
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 24.0, 0.0, 0.0])
    t = np.arange(tg.T + 1) * tg.T_s
    follower = -5.0 - 20.0 + 27.0 * t  # front bumper, 20 m behind the ego's rear at 27 m/s
    y_ref = float(ROAD.lane_center(2))
    rear = LaneChangeController(tg, vp, ROAD).solve(
        X0, y_ref, None, 5.0, (0.0, 0.0), follower, np.full(tg.T + 1, 27.0)
    )
    plain = LaneChangeController(paper, vp, ROAD).solve(
        X0, y_ref, None, 5.0, (0.0, 0.0), follower, np.full(tg.T + 1, 27.0)
    )
    assert not rear.fallback and not plain.fallback
    np.testing.assert_allclose(rear.rear_gap, rear.trajectory[:, 0] - vp.b - follower, atol=1e-9)
    assert rear.a > plain.a + 0.5
    assert rear.rear_gap.min() > plain.rear_gap.min() + 1.0
    assert rear.rear_gap[-1] > plain.rear_gap[-1] + 5.0


@pytest.mark.parametrize("v0, gap, v_l", [(22.0, 30.0, 16.0), (25.0, 15.0, 20.0)])
def test_a_cold_start_with_the_leader_inside_the_desired_gap_is_solved_not_braked_blindly(vp, v0, gap, v_l):
    """No previous solution and a leader well inside d0 + t_h u: the warm-start cap of iterations is not
    enough from the straight-ahead guess, the cold retry's is; the NMPC brakes as hard as it needs
    (a_min) instead of the fallback's moderate braking."""
    cp = _preset("time_gap")
    ctrl = LaneChangeController(cp, vp, ROAD)
    y = float(ROAD.lane_center(1))
    t = np.arange(cp.T + 1) * cp.T_s
    res = ctrl.solve(np.array([0.0, y, 0.0, v0, 0.0, 0.0]), y, 5.0 + gap + v_l * t, 5.0, np.zeros(2))
    assert not res.fallback and ctrl.n_retries == 1
    assert res.a == pytest.approx(cp.a_min, abs=1e-3) and res.a < -cp.fallback_brake
    capped = LaneChangeController(dataclasses.replace(cp, retry_max_iter=cp.max_iter), vp, ROAD)
    assert capped.solve(np.array([0.0, y, 0.0, v0, 0.0, 0.0]), y, 5.0 + gap + v_l * t, 5.0, np.zeros(2)).fallback


def test_low_speed_lane_change_behind_a_slow_leader(vp):
    """Behind a leader that braked to 7.5 m/s the ego changes lanes at its speed: every step solves (the
    model's slip speed is floored where one 0.1 s RK4 step would diverge: controller/mpc/vehicle.py;
    without it every solve from the lane change on failed) and the ego settles in the target lane,
    overshooting by less than half a metre (the floored model's lateral response is slower than the car's),
    keeping its gap."""
    ctrl = LaneChangeController(_preset("time_gap"), vp, ROAD)
    cp = ctrl.params
    X0 = np.array([0.0, ROAD.lane_center(1), 0.0, 7.5, 0.0, 0.0])
    y_ref = float(ROAD.lane_center(2))
    t = np.arange(cp.T + 1) * cp.T_s
    leader = lambda k: 5.0 + 20.0 + 7.5 * (k * cp.T_s + t)  # noqa: E731 - in the target lane, 20 m ahead
    X, log = run(ctrl, vp, X0, y_ref, 80, leader)
    assert ctrl.n_fallbacks == 0
    ys = np.array([x[1] for x, _, _ in log])
    assert abs(X[1] - y_ref) < 0.2 and ys.max() < y_ref + 0.5
    assert max(abs(x[2]) for x, _, _ in log) < math.radians(15.0)
    assert min(leader(k)[0] - 5.0 - x[0] for k, (x, _, _) in enumerate(log)) > 2 * vp.b
