import numpy as np

from datagen.labels import (
    BRAKING,
    KEEP,
    LEFT_CHANGE,
    NORMAL,
    RIGHT_CHANGE,
    LabelSpec,
    lateral_labels,
    longitudinal_labels,
)

LABELS = LabelSpec()


def test_left_change_labels_the_plus_minus_4s_window_sumo_ids():
    # SUMO: lane index grows to the left; the change happens between frame 99 and 100.
    lane = np.array([1] * 100 + [2] * 100)
    lab = lateral_labels(lane, LABELS, left_step=+1)
    expected = np.full(200, KEEP)
    expected[100 - 40 : 100 + 40] = LEFT_CHANGE
    np.testing.assert_array_equal(lab, expected)


def test_direction_follows_motion_not_id_sign_ngsim_ids():
    # NGSIM: lane ids grow to the right, so 3 -> 2 is a change to the LEFT and 2 -> 3 to the right.
    to_left = np.array([3] * 60 + [2] * 60)
    to_right = np.array([2] * 60 + [3] * 60)
    assert lateral_labels(to_left, LABELS, left_step=-1)[60] == LEFT_CHANGE
    assert lateral_labels(to_right, LABELS, left_step=-1)[60] == RIGHT_CHANGE
    # The same id sequence means the opposite maneuver under SUMO's convention.
    assert lateral_labels(to_left, LABELS, left_step=+1)[60] == RIGHT_CHANGE


def test_keep_lane_far_from_a_change():
    lane = np.array([0] * 50 + [1] * 150)
    lab = lateral_labels(lane, LABELS, left_step=+1)
    assert lab[150] == KEEP and lab[89] == LEFT_CHANGE and lab[90] == KEEP


def test_braking_by_the_speed_ratio_rule():
    dt = 0.1
    # 25 m/s for 10 s, then 15 m/s: the future/past ratio 0.6 < 0.8 marks braking just before the drop.
    v = np.r_[np.full(100, 25.0), np.full(100, 15.0)]
    y = np.cumsum(v * dt)
    lab = longitudinal_labels(y, LABELS)
    assert lab[99] == BRAKING
    assert lab[20] == NORMAL  # constant speed ahead
    # A mild slow-down (ratio 0.9) is not braking.
    v2 = np.r_[np.full(100, 25.0), np.full(100, 22.5)]
    lab2 = longitudinal_labels(np.cumsum(v2 * dt), LABELS)
    assert np.all(lab2 == NORMAL)


def test_track_ends_are_normal():
    y = np.cumsum(np.full(10, 2.0))
    lab = longitudinal_labels(y, LABELS)
    assert lab[0] == NORMAL and lab[-1] == NORMAL
