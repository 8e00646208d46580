import dataclasses

import numpy as np
from conftest import evaluate_params

from controller.loop.perception import Observation, Perception, PerceptionParams, lane_neighbours

ROAD = evaluate_params("road")


def test_hand_placed_scene_lists_the_right_leaders_and_followers():
    # Ego in lane 1 with its front bumper at x = 500.
    ids = [11, 12, 13, 14, 15, 16]
    lanes = np.array([1, 1, 2, 2, 0, 0])
    lon = np.array([530.0, 560.0, 520.0, 480.0, 450.0, 503.0])
    length = np.array([5.0, 5.0, 12.0, 5.0, 5.0, 5.0])
    lat = ROAD.lane_center(lanes)
    speed = np.full(6, 25.0)
    nb = lane_neighbours(ROAD, 1, 500.0, 5.0, ids, lanes, lat, lon, speed, length)
    assert sorted(nb.lanes) == [-1, 0, 1]
    assert nb.leaders[0].vid == 11 and np.isclose(nb.leaders[0].gap, 530 - 5 - 500)
    assert nb.followers[0] is None
    assert nb.leaders[1].vid == 13 and np.isclose(nb.leaders[1].gap, 520 - 12 - 500)  # a truck's real length
    assert nb.followers[1].vid == 14 and np.isclose(nb.followers[1].gap, 500 - 5 - 480)
    assert nb.leaders[-1].vid == 16 and nb.leaders[-1].gap < 0  # overlapping: its front is ahead of the ego's
    assert nb.followers[-1].vid == 15


def test_edge_lanes_have_no_neighbour_lane_beyond_the_road():
    nb = lane_neighbours(
        ROAD, 2, 0.0, 5.0, [], np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)
    )
    assert sorted(nb.lanes) == [-1, 0]
    assert nb.leaders[0] is None and nb.followers[-1] is None


def test_perception_histories_range_and_scene():
    params = PerceptionParams(perception_range=110.0, history_frames=30, track_range=160.0, include_ego=True)
    p = Perception(params, ROAD, 5.0)
    for k in range(40):
        seen = np.array([True, k >= 35, True])  # "b" appears late: its history is partly unobserved
        others = Observation(
            ids=[v for v, s in zip(["a", "b", "far"], seen, strict=True) if s],
            lat=np.array([-4.8, -1.6, -8.0])[seen],
            lon=np.array([100.0 + 2.5 * k + 30, 100.0 + 2.5 * k - 50, 100.0 + 2.5 * k + 140])[seen],
            speed=np.full(3, 25.0)[seen],
            length=np.full(3, 5.0)[seen],
        )
        p.observe(k, "ego", -4.8, 100.0 + 2.5 * k, others if k >= 5 else Observation([], *(np.zeros(0),) * 4))
    scene = p.scene()
    # The ego first, then the vehicles within 110 m; "far" (140 m ahead) is tracked but not in the scene.
    assert len(scene) == 3
    assert scene.history.shape == (3, 31, 2)
    assert np.all(np.isfinite(scene.history[0]))  # the ego: 40 frames seen
    np.testing.assert_allclose(np.diff(scene.history[1, :, 1]), 2.5)
    assert list(scene.lane) == [1, 1, 2]
    late = scene.history[2]  # "b", observed in the last 5 frames (35..39) only
    assert np.all(np.isnan(late[:-5])) and np.all(np.isfinite(late[-5:]))
    np.testing.assert_allclose(late[-5:, 1], 100.0 + 2.5 * np.arange(35, 40) - 50)
    nb = p.neighbours()
    assert nb.leaders[0].vid == scene.ids[1] and np.isclose(nb.leaders[0].gap, 25.0)
    assert nb.followers[1].vid == scene.ids[2]
    # the ablation perception.include_ego=false: the same scene without the ego
    p.params = dataclasses.replace(params, include_ego=False)
    no_ego = p.scene()
    assert list(no_ego.ids) == list(scene.ids[1:]) and np.array_equal(
        no_ego.history, scene.history[1:], equal_nan=True
    )
