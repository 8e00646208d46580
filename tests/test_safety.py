"""Two-sided safety of an episode (controller/loop/trace.py safety_summary) on hand-made traces."""

import math

import numpy as np
import pandas as pd
import pytest
from conftest import evaluate_params

from controller.loop.trace import SAFETY_KEYS, lane_change_aborts, safety_summary, spells, time_headway

LOOP = evaluate_params("loop")
DT = 0.1


def _trace(n, **cols):
    base = {
        "lane": np.ones(n, int),
        "target_lane": np.ones(n, int),
        "speed": np.full(n, 25.0),
        "accel": np.zeros(n),
        "leader_gap": np.full(n, 50.0),
        "follower_gap": np.full(n, 30.0),
        "rear_ttc": np.full(n, math.inf),
        "after_lane_change": np.zeros(n, bool),
        "imposed_decel": np.zeros(n),
    }
    base.update(cols)
    return pd.DataFrame(base)


def test_spells_count_contiguous_runs():
    assert spells([0, 1, 1, 0, 1, 0, 0, 1, 1, 1]) == 3
    assert spells([]) == 0 and spells([1]) == 1


def test_lane_change_aborts_count_targets_dropped_half_way():
    lane = [1, 1, 1, 2, 2, 2, 2, 2]
    done = [1, 2, 2, 2, 2, 1, 1, 1]  # 1 -> 2 reached, then a new manoeuvre 2 -> 1 starts: no abort
    assert lane_change_aborts(lane, done) == 0
    lane = [1, 1, 1, 1, 1, 1]
    back = [1, 2, 2, 1, 1, 1]  # 1 -> 2 given up before the ego got to lane 2
    assert lane_change_aborts(lane, back) == 1


def test_time_headway_skips_steps_without_a_leader():
    np.testing.assert_allclose(time_headway([50.0, math.inf, 27.0], [25.0, 25.0, 27.0]), [2.0, 1.0])


def test_safety_summary_on_a_hand_made_trace():
    n = 100
    accel = np.zeros(n)
    accel[10:15] = -3.5  # one hard brake held 0.5 s
    accel[40] = -4.0  # and a second one
    accel[60] = -2.9  # not a hard brake (threshold 3 m/s^2 in conf)
    imposed = np.zeros(n)
    imposed[20:23] = 3.2
    imposed[80] = 1.0
    lane = np.ones(n, int)
    lane[50:] = 2  # a lane change at step 50
    after = np.zeros(n, bool)
    after[50:80] = True  # the 3 s window after it
    follower_gap = np.full(n, 30.0)
    follower_gap[55] = 8.0  # the new follower close behind, in the window
    follower_gap[5] = 12.0
    rear_ttc = np.full(n, math.inf)
    rear_ttc[55] = 2.0
    rear_ttc[5] = 6.0
    leader_gap = np.full(n, 50.0)
    leader_gap[:10] = math.inf
    tr = _trace(
        n,
        accel=accel,
        imposed_decel=imposed,
        lane=lane,
        target_lane=lane,
        after_lane_change=after,
        follower_gap=follower_gap,
        rear_ttc=rear_ttc,
        leader_gap=leader_gap,
    )
    s = safety_summary(tr, DT, LOOP)
    assert set(s) == set(SAFETY_KEYS)
    assert LOOP.hard_brake_mps2 == 3.0 and LOOP.lane_change_rear_window_s == 3.0
    assert s["hard_brakes"] == 2 and s["imposed_hard_brakes"] == 1
    assert s["imposed_decel_max_mps2"] == pytest.approx(3.2)
    assert s["rear_min_gap_m"] == 8.0 and s["rear_min_ttc_s"] == 2.0
    assert s["rear_min_gap_after_lc_m"] == 8.0 and s["rear_min_ttc_after_lc_s"] == 2.0
    assert s["time_headway_s_median"] == pytest.approx(2.0) and s["time_headway_s_p5"] == pytest.approx(2.0)
    assert s["lane_change_aborts"] == 0


def test_no_lane_change_gives_nan_after_lane_change_keys():
    s = safety_summary(_trace(50), DT, LOOP)
    assert math.isnan(s["rear_min_gap_after_lc_m"]) and math.isnan(s["rear_min_ttc_after_lc_s"])
    assert s["rear_min_gap_m"] == 30.0 and s["rear_min_ttc_s"] == math.inf and s["hard_brakes"] == 0
