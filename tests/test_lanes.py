"""controller/loop/lanes.py: predicted lane envelopes, modes and margins on hand-built predictions, and the
paper's preset reproducing the decisions of the current-lane leaders and followers on a recorded scene."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import evaluate_params, paper_prediction

from controller.loop.driver import MPCDriver, StepInfo
from controller.loop.lanes import Forecast, candidates, lane_envelopes, mode_paths
from controller.loop.perception import lane_neighbours
from controller.loop.scene import PerceivedScene
from controller.mpc.decision import EgoLongState, LaneChangeDecision, LaneScene
from datagen.dataset import load_split
from datagen.road import Road

ROAD = Road()
T = 50
DT = 0.1
EGO_LANE = 1  # center -4.8 m, between -6.4 and -3.2 m
LEFT_CENTER = float(ROAD.lane_center(2))  # -1.6 m


def forecast(vid, lat, lon, length=5.0, width=1.8, margin=None) -> Forecast:
    """One path over k = 0..T from per-step lateral and longitudinal positions (scalars broadcast)."""
    lat = np.broadcast_to(np.asarray(lat, float), (T + 1,))
    lon = np.broadcast_to(np.asarray(lon, float), (T + 1,))
    paths = np.stack([lat, lon], axis=1)[None]
    m = np.zeros_like(paths) if margin is None else np.broadcast_to(margin, paths.shape)
    return Forecast(vid, paths, m, length, width)


def envelopes(forecasts, ego_lon=0.0, kappa=0.0, occupancy="predicted"):
    return lane_envelopes(forecasts, ego_lon, [0, 1, 2], ROAD, kappa, DT, T + 1, occupancy)


def test_a_vehicle_drifting_into_the_ego_lane_becomes_its_leader_from_the_step_it_arrives():
    k = np.arange(T + 1)
    lon_cut = 30.0 + 20.0 * DT * k  # 30 m ahead, 20 m/s
    lat_cut = LEFT_CENTER - 0.1 * k  # drifts right 1 m/s
    far = forecast(2, float(ROAD.lane_center(EGO_LANE)), 80.0 + 25.0 * DT * k)
    env = envelopes([forecast(1, lat_cut, lon_cut), far])
    # its right edge (lat - 0.9) passes the lane line -3.2 m when lat < -2.3 m: from k = 8 on
    arrive = int(np.flatnonzero(lat_cut - 0.9 < -3.2)[0])
    assert arrive == 8
    own = env[EGO_LANE]
    np.testing.assert_allclose(own.leader_rear[:arrive], (80.0 + 25.0 * DT * k - 5.0)[:arrive])
    np.testing.assert_allclose(own.leader_rear[arrive:], (lon_cut - 5.0)[arrive:])
    assert (own.leader_id[:arrive] == 2).all() and (own.leader_id[arrive:] == 1).all()
    # it leads the left lane while its footprint still overlaps it (left edge above -3.2 m: lat > -4.1)
    left = env[2]
    stays = lat_cut + 0.9 > -3.2
    np.testing.assert_allclose(left.leader_rear[stays], (lon_cut - 5.0)[stays])
    assert np.isnan(left.leader_rear[~stays]).all()
    # with occupancy=current (the paper's) it stays in the left lane all horizon
    cur = envelopes([forecast(1, lat_cut, lon_cut), far], occupancy="current")
    assert (cur[EGO_LANE].leader_id == 2).all() and (cur[2].leader_id == 1).all()


def test_footprints_use_each_vehicle_width_and_the_lateral_margin():
    off = float(ROAD.lane_center(EGO_LANE)) + 0.5  # 0.5 m towards the left lane line (1.1 m from it)
    car = envelopes([forecast(1, off, 40.0, width=1.8)])  # edge 0.2 m short of the line
    truck = envelopes([forecast(1, off, 40.0, length=12.0, width=2.5)])  # edge 0.15 m across it
    assert not car[2].has_leader and car[EGO_LANE].has_leader
    assert truck[2].has_leader and truck[EGO_LANE].has_leader
    np.testing.assert_allclose(truck[2].leader_rear, 40.0 - 12.0)
    # a lateral margin of 0.3 m (kappa = 1) widens the car's footprint across the line too
    margin = np.array([0.3, 0.0])
    wide = envelopes([forecast(1, off, 40.0, margin=margin)], kappa=1.0)
    assert wide[2].has_leader
    assert not envelopes([forecast(1, off, 40.0, margin=margin)], kappa=0.0)[2].has_leader


def test_an_empty_lane_has_no_leader_nor_follower_and_the_decision_sees_a_free_lane():
    env = envelopes([forecast(1, float(ROAD.lane_center(EGO_LANE)), 30.0)])
    for lane in (0, 2):
        e = env[lane]
        assert not e.has_leader and not e.has_follower
        assert np.isnan(e.leader_rear).all() and np.isnan(e.follower_front).all()
        assert (e.leader_id == -1).all() and (e.follower_id == -1).all()
    assert envelopes([])[1].leader_rear.shape == (T + 1,)


def test_margins_move_the_leader_back_and_the_follower_forward():
    k = np.arange(T + 1)
    margin = np.zeros((T + 1, 2))
    margin[:, 1] = 0.05 * k  # longitudinal margin growing over the horizon
    lat = float(ROAD.lane_center(2))
    lead = forecast(1, lat, 30.0 + 2.5 * k, margin=margin)
    foll = forecast(2, lat, -30.0 + 2.6 * k, margin=margin)
    env = envelopes([lead, foll], kappa=2.0)[2]
    np.testing.assert_allclose(env.leader_rear, 30.0 + 2.5 * k - 5.0 - 2.0 * 0.05 * k)
    np.testing.assert_allclose(env.follower_front, -30.0 + 2.6 * k + 2.0 * 0.05 * k)
    np.testing.assert_allclose(env.follower_speed, 26.0)  # the path's own speed, not the margin's
    # the nearest vehicle behind is the follower: a farther one does not replace it
    env2 = envelopes([foll, forecast(3, lat, -60.0 + 2.6 * k)])[2]
    assert (env2.follower_id == 2).all()


def test_mode_paths_most_likely_weighted_and_modes():
    n = 4
    modes = np.zeros((3, n, 2))
    modes[0, :, 1] = 10.0  # keep
    modes[1, :, 1] = 20.0  # a second mode
    modes[2, :, 1] = 30.0
    modes[1, :, 0] = 1.0
    probs = np.array([0.65, 0.3, 0.05])
    spread = np.full((3, n, 2), 0.5)
    ml, ml_s = mode_paths(modes, probs, spread, "most_likely", 0.1)
    assert ml.shape == (1, n, 2) and (ml[0, :, 1] == 10.0).all() and (ml_s == 0.5).all()
    w, w_s = mode_paths(modes, probs, spread, "weighted", 0.1)
    mean_lon = 0.65 * 10 + 0.3 * 20 + 0.05 * 30
    np.testing.assert_allclose(w[0, :, 1], mean_lon)
    np.testing.assert_allclose(w[0, :, 0], 0.3)
    var_lon = 0.25 + (0.65 * (10 - mean_lon) ** 2 + 0.3 * (20 - mean_lon) ** 2 + 0.05 * (30 - mean_lon) ** 2)
    np.testing.assert_allclose(w_s[0, :, 1], np.sqrt(var_lon))
    # every mode with p >= p_min: the p = 0.3 mode counts, the p = 0.05 one does not
    m, m_s = mode_paths(modes, probs, spread, "modes", 0.1)
    assert m.shape == (2, n, 2) and sorted(m[:, 0, 1]) == [10.0, 20.0] and m_s.shape == (2, n, 2)
    # the most likely mode always enters, even below p_min
    only, _ = mode_paths(modes, probs, None, "modes", 0.9)
    assert only.shape == (1, n, 2) and (only[0, :, 1] == 10.0).all()


def test_a_possible_cut_in_mode_enters_the_ego_lane_envelope_with_use_modes():
    """A vehicle in the left lane that keeps its lane with p = 0.7 and cuts in with p = 0.3: with
    use=modes the cut-in mode leads the ego's lane, with most_likely it does not."""
    k = np.arange(T + 1)
    keep = np.stack([np.full(T + 1, LEFT_CENTER), 30.0 + 2.0 * k], axis=1)
    cut = np.stack([LEFT_CENTER - 0.1 * k, 30.0 + 2.0 * k], axis=1)
    modes, probs = np.stack([keep, cut]), np.array([0.7, 0.3])
    for use, expect in (("modes", True), ("most_likely", False)):
        paths, _ = mode_paths(modes, probs, None, use, 0.2)
        f = Forecast(1, paths, np.zeros_like(paths), 5.0, 1.8)
        assert envelopes([f])[EGO_LANE].has_leader is expect


def test_candidates_and_bad_settings():
    lanes = np.array([0, 1, 2, 0, 2])
    assert candidates(0, lanes, 1).tolist() == [0, 1, 3]
    assert candidates(0, lanes, 2).tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="prediction.use 'best' unknown"):
        dataclasses.replace(paper_prediction(), use="best")
    with pytest.raises(ValueError, match="prediction.margin"):
        dataclasses.replace(paper_prediction(), margin="3sigma")


def test_the_decision_treats_steps_without_a_vehicle_as_free():
    """NaN in a lane's leader (a vehicle that arrives during the horizon) voids its gap term and bound
    there: the same LP optimum as a leader far away at those steps."""
    dec = LaneChangeDecision(evaluate_params("decision"), ROAD)
    ego = EgoLongState(s=0.0, v=25.0)
    k = np.arange(T + 1)
    lead = 35.0 + 20.0 * DT * k
    gappy, far = lead.copy(), lead.copy()
    gappy[:20] = np.nan
    far[:20] = 1e4
    a = dec.lp.solve(ego, LaneScene(1, leader_pos=gappy, leader_length=5.0), current=True)
    b = dec.lp.solve(ego, LaneScene(1, leader_pos=far, leader_length=5.0), current=True)
    assert a.feasible and b.feasible
    assert a.cost == pytest.approx(b.cost, abs=1e-7)
    np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-6)
    assert np.isfinite(a.cost)


# ------------------------------------------------------------------ the paper's preset on a recorded scene


def _perception_at(scene: PerceivedScene, ego_row: int, road: Road):
    """What :class:`controller.loop.perception.Perception` gives the driver, cut from a recorded scene with
    one recorded vehicle as the ego (first)."""
    order = np.r_[ego_row, np.delete(np.arange(len(scene)), ego_row)]
    ok = np.all(np.isfinite(scene.history[order, -1]), axis=1)
    order = order[ok]
    sub = PerceivedScene(scene.ids[order], scene.lane[order], scene.history[order], np.full(len(order), 5.0))
    lat, lon = sub.history[:, -1, 0], sub.history[:, -1, 1]
    near = np.abs(lon - lon[0]) <= 110.0
    sub = PerceivedScene(sub.ids[near], sub.lane[near], sub.history[near], sub.lengths[near])
    lat, lon = lat[near], lon[near]
    lanes = road.lane_of(lat)
    speed = (sub.history[:, -1, 1] - sub.history[:, -2, 1]) / DT
    members = (sub.ids.tolist(), lanes, lat, lon, speed, sub.lengths)
    perception = SimpleNamespace(
        scene_members=lambda: members,
        scene=lambda: sub,
        member_widths=lambda: np.full(len(sub), np.nan),
    )
    nbrs = lane_neighbours(
        road, lanes[0], lon[0], 5.0, sub.ids[1:], lanes[1:], lat[1:], lon[1:], speed[1:], sub.lengths[1:]
    )
    return perception, nbrs, float(speed[0])


def _todays_scenes(predictor, perception, nbrs) -> dict[int, LaneScene]:
    """The current-lane leaders and followers with their predicted longitudinal positions, as the driver
    fed the decision before the lane envelopes (the three leaders and the neighbour lanes' followers)."""
    wanted = [nb for nb in nbrs.leaders.values() if nb is not None]
    wanted += [nb for off, nb in nbrs.followers.items() if nb is not None and off != 0]
    ids = sorted({nb.vid for nb in wanted})
    preds = {}
    if ids:
        res = predictor.predict(perception.scene(), np.array(ids))
        preds = {v: res.positions[i] for i, v in enumerate(ids)}

    def long(nb):
        return None if nb is None else np.r_[nb.pos, preds[nb.vid][:T, 1]]

    scenes = {}
    for off, ln in nbrs.lanes.items():
        lead, foll = nbrs.leaders[off], nbrs.followers[off]
        scenes[ln] = LaneScene(
            lane=ln,
            leader_pos=long(lead),
            leader_length=lead.length if lead else 5.0,
            follower_pos=long(foll) if off != 0 else None,
            follower_length=foll.length if foll else 5.0,
        )
    return scenes


@pytest.mark.parametrize("policy", ["frozen_time", "cslstm"])
def test_the_paper_preset_reproduces_the_current_lane_decisions_on_a_recorded_scene(recorded_dataset, policy):
    predictor = evaluate_params(f"predictors.{policy}")
    params = dataclasses.replace(evaluate_params("decision"), evaluate_all_lanes=True)
    decision = LaneChangeDecision(params, ROAD)
    split = load_split(recorded_dataset, "test")
    driver = MPCDriver(
        predictor,
        decision,
        controller=None,
        vehicle=evaluate_params("vehicle"),
        road=ROAD,
        ego=SimpleNamespace(length=5.0),
        settle_tol_y=0.2,
        prediction=paper_prediction(),
    )
    rng = np.random.default_rng(0)
    compared = considered = 0
    for ds_id in np.unique(split.traj[:, 0]).astype(int):
        rows = split.traj[split.traj[:, 0] == ds_id]
        for frame in rng.choice(np.unique(rows[:, 2]).astype(int), size=4, replace=False):
            scene = PerceivedScene.from_split(split, ds_id, int(frame), ROAD)
            full = np.flatnonzero(np.all(np.isfinite(scene.history[:, -2:]), axis=(1, 2)))
            for ego_row in rng.choice(full, size=min(3, len(full)), replace=False):
                perception, nbrs, v = _perception_at(scene, int(ego_row), ROAD)
                lat0, lon0 = scene.history[ego_row, -1]
                driver.plant.reset(np.array([lon0, lat0, 0.0, v, 0.0, 0.0]))
                lane = int(ROAD.lane_of(lat0))
                ego = EgoLongState(s=float(lon0), v=v)
                new = decision.decide(
                    ego, lane, driver.lane_scenes(driver.predict_lanes(perception, nbrs, StepInfo()), lane)
                )
                old = decision.decide(ego, lane, _todays_scenes(predictor, perception, nbrs))
                assert new.l_sw == old.l_sw
                for key in (-1, 0, 1):
                    assert new.costs[key] == pytest.approx(old.costs[key], rel=1e-6, abs=1e-6), (
                        ds_id,
                        frame,
                        key,
                    )
                compared += 1
                considered += bool(old.considered)
    assert compared >= 10
    assert considered >= 1, "the scenes should include a leader close enough to consider a change"


# ------------------------------------------------------------------ follower-aware lane change: the abort


def _two_vehicle_perception(follower_gap: float, follower_speed: float, ego_speed: float):
    """The ego 0.3 m into its change from lane 1 to lane 2, and one vehicle in lane 2 behind it."""
    k = np.arange(-30, 1) * DT
    ego_lon = 100.0 + ego_speed * k
    f_lon = 100.0 - 5.0 - follower_gap + follower_speed * k
    y_ego = float(ROAD.lane_center(1)) + 0.3
    hist = np.stack(
        [np.stack([np.full_like(k, y_ego), ego_lon], 1), np.stack([np.full_like(k, LEFT_CENTER), f_lon], 1)]
    )
    scene = PerceivedScene.from_histories(np.array([1, 2]), hist, ROAD, np.array([5.0, 5.0]))
    lat, lon = hist[:, -1, 0], hist[:, -1, 1]
    lanes = ROAD.lane_of(lat)
    speed = np.array([ego_speed, follower_speed])
    members = ([1, 2], lanes, lat, lon, speed, scene.lengths)
    perception = SimpleNamespace(
        scene_members=lambda: members, scene=lambda: scene, member_widths=lambda: np.full(2, np.nan)
    )
    nbrs = lane_neighbours(
        ROAD, lanes[0], lon[0], 5.0, [2], lanes[1:], lat[1:], lon[1:], speed[1:], scene.lengths[1:]
    )
    return perception, nbrs, np.array([lon[0], y_ego, 0.0, ego_speed, 0.0, 0.0])


def _driver(control):
    from controller.mpc.control import LaneChangeController

    return MPCDriver(
        evaluate_params("predictors.frozen_time"),
        LaneChangeDecision(evaluate_params("decision"), ROAD),
        LaneChangeController(control, evaluate_params("vehicle"), ROAD),
        vehicle=evaluate_params("vehicle"),
        road=ROAD,
        ego=SimpleNamespace(length=5.0),
        settle_tol_y=0.2,
        prediction=dataclasses.replace(paper_prediction(), occupancy="predicted"),
    )


@pytest.mark.parametrize(
    "gap, speed, aborted", [(15.0, 35.0, True), (40.0, 25.0, False)], ids=["closing", "opening"]
)
def test_a_lane_change_is_given_up_when_the_target_lanes_follower_closes_the_gap(gap, speed, aborted):
    from controller.loop.trace import lane_change_aborts

    control = dataclasses.replace(evaluate_params("control"), codegen=False)  # control=time_gap
    driver = _driver(control)
    perception, nbrs, X0 = _two_vehicle_perception(gap, speed, ego_speed=25.0)
    driver.reset(X0)
    driver.target_lane, driver.lane_change_from = 2, 1  # a change to the left lane under way
    info = driver.step(perception, nbrs)
    assert not info.control_fallback
    assert info.aborted is aborted
    assert info.target_lane == (1 if aborted else 2)
    if aborted:  # the NMPC now steers back to the lane it left, and the episode counts the abort
        assert driver.last_control.trajectory[-1, 1] == pytest.approx(float(ROAD.lane_center(1)), abs=0.3)
        assert lane_change_aborts(np.array([1, 1, 1]), np.array([2, 2, info.target_lane])) == 1
    else:  # the rear hinge planned the gap above the safe value
        assert np.min(driver.last_control.rear_gap) >= control.rear_abort_gap
    # the paper's NMPC (no rear gap, no abort) keeps going into the closing gap
    paper = _driver(dataclasses.replace(control, lambda_r=0.0, rear_abort_gap=None))
    paper.reset(X0)
    paper.target_lane, paper.lane_change_from = 2, 1
    assert paper.step(perception, nbrs).target_lane == 2
