"""cslstm/margins.py and prediction.margin=risk: equal-risk margins fitted to hold their risk, frozen time's
binned by the motion each history shows (a lane-keeping truck keeps its lane), and the one-line refusals."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, compose_config, evaluate_params

from controller.loop.driver import MPCDriver, StepInfo
from controller.loop.perception import lane_neighbours
from controller.loop.scene import PerceivedScene
from controller.mpc.decision import LaneChangeDecision
from cslstm import margins
from cslstm.baselines import frozen_time, observed_motion
from cslstm.export import read_embedded
from datagen.road import Road

ROAD = Road()
DT = 0.1
RISKS = [0.02, 0.05, 0.1]
CKPT = ROOT / "checkpoints" / "cslstm.pt"


def gaussian_errors(
    rng, n: int, points: int, true_sigma: np.ndarray, reported: float
) -> margins.SampleErrors:
    """A Gaussian predictor: errors drawn from N(0, true_sigma) per point and axis, its reported sigma
    ``reported`` x the true one (a wrong scale), frozen time's errors likewise in metres, and the motion
    that bins them: half the samples at rest (errors x 1), half moving (errors x 4)."""
    moving = rng.random(n) < 0.5
    widen = np.where(moving, 4.0, 1.0)[:, None, None]
    err = rng.standard_normal((n, points, 2)) * true_sigma * widen
    motion = np.c_[np.where(moving, 1.0, 0.0), np.where(moving, 2.0, 0.0)]  # |v_lat| m/s, |a_lon| m/s^2
    sigma = np.broadcast_to(reported * true_sigma * widen, err.shape)
    frames = list(range(2, 2 * points + 1, 2))
    return margins.SampleErrors(frames, err, sigma, err.copy(), np.ones((n, points), bool), motion)


EDGES = {"lat": [0.5], "leader": [1.0], "follower": [1.0]}


@pytest.mark.parametrize("predictor", ["cslstm", "frozen_time"])
def test_the_fitted_margins_hold_their_risk_on_fresh_samples_of_a_gaussian_predictor(predictor):
    rng = np.random.default_rng(0)
    true_sigma = np.stack([np.linspace(0.05, 0.5, 5), np.linspace(0.2, 3.0, 5)], axis=1)  # (P, 2) lat, lon
    fit_on = gaussian_errors(rng, 40000, 5, true_sigma, reported=0.4)  # sigma 2.5 x too small
    check_on = gaussian_errors(rng, 40000, 5, true_sigma, reported=0.4)
    edges = {} if predictor == "cslstm" else EDGES
    entry = margins.fit(fit_on, predictor, RISKS, edges, min_samples=100)
    for i, risk in enumerate(RISKS):
        if predictor == "cslstm":  # before: the reported sigma x the Gaussian quantile passes far more often
            raw = margins.scores(check_on, predictor)[..., 1] > 1.6449  # z of 5 %: P(Z > 0.66) = 25 %
            assert raw.mean() > 0.2
        got = margins.exceedance(check_on, predictor, entry, i)
        for tail in margins.TAILS:
            assert np.max(np.abs(np.asarray(got[tail]) - risk)) < 0.01, (tail, risk, got[tail])
    if predictor == "cslstm":  # the scale recovers the wrong sigma: 2.5 x the Gaussian quantile
        lat = np.asarray(entry["lat"])[RISKS.index(0.05), 0]  # |err| two-sided: z of 2.5 %
        np.testing.assert_allclose(lat, 2.5 * 1.95996, rtol=0.05)
    else:  # the moving bin's margins are 4 x the resting one's
        lead = np.asarray(entry["leader"])[RISKS.index(0.05)]
        np.testing.assert_allclose(lead[1] / lead[0], 4.0, rtol=0.1)


def test_observed_motion_is_the_lateral_speed_and_longitudinal_acceleration_of_the_history():
    k = np.arange(-30, 1) * DT  # s, the last frame now
    lat = -4.8 + 0.7 * k  # 0.7 m/s
    lon = 100.0 + 25.0 * k - 0.5 * 1.5 * k**2  # braking at 1.5 m/s^2 (speed 25 m/s now)
    h = np.stack([lat, lon], axis=1)[None]
    mo = observed_motion(h, 10.0, velocity_frames=1, accel_frames=5)
    np.testing.assert_allclose(mo[0], [0.7, 1.5], rtol=1e-6)
    # what frozen time predicts with: its lateral velocity is the one binned
    np.testing.assert_allclose((frozen_time(h, 1)[0, 0, 0] - lat[-1]) / DT, 0.7)
    short = h[:, -3:]  # too short for the acceleration; unobserved now: nothing
    np.testing.assert_allclose(observed_motion(short, 10.0)[0], [0.7, 0.0], rtol=1e-6)
    gone = h.copy()
    gone[:, -1] = np.nan
    np.testing.assert_array_equal(observed_motion(gone, 10.0)[0], [0.0, 0.0])


def _scene(truck_lat_speed: float, car_lat_speed: float):
    """The ego in lane 1, a 2.5 m truck 30 m ahead centred in lane 2 and a car 50 m ahead in lane 0,
    both at 25 m/s, each with the lateral speed given."""
    k = np.arange(-30, 1) * DT
    rows = [
        (float(ROAD.lane_center(1)), 0.0, 100.0, 25.0),  # the ego
        (float(ROAD.lane_center(2)), truck_lat_speed, 130.0, 25.0),  # the truck
        (float(ROAD.lane_center(0)), car_lat_speed, 150.0, 25.0),  # the car
    ]
    hist = np.stack([np.stack([y + vy * k, x + vx * k], 1) for y, vy, x, vx in rows])
    scene = PerceivedScene.from_histories(np.array([1, 2, 3]), hist, ROAD, np.array([5.0, 12.0, 5.0]))
    lat, lon = hist[:, -1, 0], hist[:, -1, 1]
    lanes = ROAD.lane_of(lat)
    speed = np.full(3, 25.0)
    members = ([1, 2, 3], lanes, lat, lon, speed, scene.lengths)
    widths = np.array([np.nan, 2.5, 1.8])
    perception = SimpleNamespace(
        scene_members=lambda: members, scene=lambda: scene, member_widths=lambda: widths
    )
    nbrs = lane_neighbours(
        ROAD, lanes[0], lon[0], 5.0, [2, 3], lanes[1:], lat[1:], lon[1:], speed[1:], scene.lengths[1:]
    )
    return perception, nbrs, scene, np.array([lon[0], lat[0], 0.0, 25.0, 0.0, 0.0])


def _risk_driver(policy: str = "frozen_time", **prediction):
    params = evaluate_params("prediction")  # conf/prediction/envelope.yaml: margin=risk at prediction.risk
    assert params.margin == "risk"
    return MPCDriver(
        evaluate_params(f"predictors.{policy}"),
        LaneChangeDecision(evaluate_params("decision"), ROAD),
        controller=None,
        vehicle=evaluate_params("vehicle"),
        road=ROAD,
        ego=SimpleNamespace(length=5.0),
        settle_tol_y=0.2,
        prediction=dataclasses.replace(params, **prediction),
    )


def test_a_lane_keeping_truck_keeps_its_lane_under_frozen_times_margin_while_a_drifting_car_gets_a_wider_one():
    driver = _risk_driver()
    perception, nbrs, scene, X0 = _scene(truck_lat_speed=0.0, car_lat_speed=0.3)
    driver.plant.reset(X0)
    env = driver.predict_lanes(perception, nbrs, StepInfo())
    # the truck leads its own lane at every step, never the ego's
    assert (env[2].leader_id == 2).all()
    assert not (env[1].leader_id == 2).any()
    # frozen time's validation RMSE, pooled over every sample, widens it into the ego's lane
    pooled = _risk_driver(margin="rmse")
    pooled.plant.reset(X0)
    assert (pooled.predict_lanes(perception, nbrs, StepInfo())[1].leader_id == 2).any()
    res = driver.predictor.predict(scene, np.array([2, 3]))
    np.testing.assert_allclose(res.motion[:, 0], [0.0, 0.3], atol=1e-9)
    now = scene.history[1:, -1]
    fc, _ = driver._forecasts(res, now, [2, 3], np.array([12.0, 5.0]), np.array([2.5, 1.8]), float(X0[0]))
    truck, car = fc[0].margin[0, 1:, 0], fc[1].margin[0, 1:, 0]  # lateral margins at steps 1..T
    half_lane = ROAD.lane_width / 2.0
    assert np.all(2.5 / 2.0 + driver.prediction.kappa * truck < half_lane)  # the widened footprint fits
    assert np.all(car >= truck) and car[-1] > truck[-1] + 1.0  # a laterally moving car: far wider
    # the leader tail is the one ahead of the ego: at least as wide as the follower tail there
    side = read_embedded(CKPT)
    m = margins.stored_margins(side, "frozen_time", driver.prediction.risk, driver.T)
    np.testing.assert_allclose(fc[0].margin[0, 1:, 1], m.at(res.motion[:1])[0, :, 1])


def test_the_cslstm_margin_is_its_own_sigma_times_the_calibrated_scale():
    driver = _risk_driver("cslstm", use="most_likely")
    perception, nbrs, scene, X0 = _scene(truck_lat_speed=0.0, car_lat_speed=0.0)
    res = driver.predictor.predict(scene, np.array([2, 3]))
    assert not res.fallback_mask.any()
    now = scene.history[1:, -1]
    fc, _ = driver._forecasts(res, now, [2, 3], np.array([12.0, 5.0]), np.array([2.5, 1.8]), float(X0[0]))
    scale = margins.stored_margins(read_embedded(CKPT), "cslstm", driver.prediction.risk, driver.T).at(None)[
        0
    ]
    T = driver.T
    np.testing.assert_allclose(fc[0].margin[0, 1:, 0], res.sigma[0, :T, 0] * scale[:, 0])
    np.testing.assert_allclose(
        fc[0].margin[0, 1:, 1], res.sigma[0, :T, 1] * scale[:, 1]
    )  # ahead: leader tail


def test_a_risk_the_sidecar_lacks_or_a_sidecar_without_risk_margins_is_refused_in_one_line(tmp_path):
    side = read_embedded(CKPT)
    with pytest.raises(ValueError) as e:
        margins.stored_margins(side, "cslstm", 0.03, 50)
    assert "\n" not in str(e.value) and "prediction.risk=0.03" in str(e.value)
    assert "python cslstm/calibrate.py" in str(e.value)
    bare = side | {"calibration": {k: v for k, v in side["calibration"].items() if k != "risk"}}
    with pytest.raises(ValueError) as e:
        margins.stored_margins(bare, "frozen_time", 0.05, 50)
    assert "\n" not in str(e.value) and "no equal-risk margins" in str(e.value)
    assert "python cslstm/calibrate.py" in str(e.value)
    # the evaluation refuses it before SUMO starts
    from controller.experiment.config import EvaluationError, check_predictors

    cfg = compose_config("evaluate", ["prediction.risk=0.03", "policies=[sumo,frozen_time]"])
    with pytest.raises(EvaluationError) as e:
        check_predictors(cfg)
    assert "\n" not in str(e.value) and "prediction.margin=risk" in str(e.value)
    assert "python cslstm/calibrate.py" in str(e.value)
    with pytest.raises(ValueError, match="prediction.risk must lie in"):
        _risk_driver(risk=0.7)
