"""The closed loop's lane-change anticipation (controller/loop/anticipation.py) on hand-built perceived
tracks and predictions, fed to the episode hook step by step as the loop would."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import evaluate_params

from controller.loop.anticipation import LaneChangeAnticipation
from controller.loop.params import AnticipationParams

ROAD = evaluate_params("road")
PARAMS = evaluate_params("anticipation")  # 3 s footprint, 5 s look-back, 0 m
DT = 0.1
STEPS = 151  # k = 0 .. 150
CROSS_K = 100  # the changing vehicles' first step in the new lane (t_c = 10 s)
HORIZON = 50  # frames the policy predicts


def _center(lane: int) -> float:
    return float(ROAD.lane_center(lane))


def _lateral(k: int, lane_from: int, lane_to: int) -> float:
    """From lane_from's center, a lateral motion from k = 80 that crosses the line at CROSS_K and ends at
    lane_to's center at k = 120."""
    a, b = _center(lane_from), _center(lane_to)
    return (
        a + (b - a) * min(max((k - 80) / 40.0, 0.0), 1.0) + (1e-3 if k == CROSS_K else 0.0) * np.sign(b - a)
    )


def _path(lat: float) -> np.ndarray:
    """A predicted path (HORIZON, 2) of [lateral, longitudinal] at a constant lateral position."""
    return np.c_[np.full(HORIZON, lat), np.linspace(1.0, 50.0, HORIZON)]


def _vehicles() -> dict[int, tuple]:
    """vid: (lateral at k, predicted path at k or None). 1: lane 1 -> 2, announced 2 s before its crossing
    (the path in lane 2 from k = 80 on); 2: lane 1 -> 0, never announced (the path stays where it is);
    3: keeps lane 1, its path entering lane 2 at k = 10, 11, 12 only (three false alarms); 4: lane 1 -> 2,
    announced from k = 80 on but not predicted at k = 95 (announced from k = 96); the ego's own row is
    not among the perceived vehicles."""
    return {
        1: (lambda k: _lateral(k, 1, 2), lambda k, y: _path(_center(2) if 80 <= k < CROSS_K else y)),
        2: (lambda k: _lateral(k, 1, 0), lambda k, y: _path(y)),
        3: (lambda k: _center(1), lambda k, y: _path(_center(2) if 10 <= k <= 12 else y)),
        4: (
            lambda k: _lateral(k, 1, 2),
            lambda k, y: None if k == 95 else _path(_center(2) if 80 <= k < CROSS_K else y),
        ),
    }


def _view(k: int, vehicles: dict, driver: bool = True):
    seen, preds = {}, {}
    for vid, (lat, pred) in vehicles.items():
        y = lat(k)
        seen[vid] = np.array([y, 20.0 * k * DT])
        p = pred(k, y)
        if p is not None:
            preds[vid] = p
    ego = 99  # in the perception's positions (the predictors' scene), not among the SUMO vehicles around it
    seen[ego] = np.array([_center(1), 0.0])
    return SimpleNamespace(
        k=k,
        perception=SimpleNamespace(current_positions=lambda: seen),
        driver=SimpleNamespace(last_predictions=preds) if driver else None,
        sumo_ids=lambda: {vid: f"veh{vid}" for vid in vehicles},
    )


def _run(vehicles: dict, driver: bool = True) -> dict:
    hook = LaneChangeAnticipation(ROAD, DT, PARAMS)
    for k in range(STEPS):
        hook.step(None, _view(k, vehicles, driver))
    return hook.summary()


def test_announced_two_seconds_ahead_never_and_after_a_missing_prediction():
    out = _run(_vehicles())
    assert out["anticipation_samples_lane_changes"] == 3
    assert sorted(out["anticipation_s"]) == pytest.approx([0.0, 0.4, 2.0])  # vehicles 2, 4, 1
    assert out["anticipation_s_median"] == pytest.approx(0.4)


def test_a_lane_keeper_alarms_only_where_its_path_enters_the_next_lane():
    out = _run(_vehicles())
    # lane-keeping steps: vehicle 3's k = 0..120 (perceived 3 s later), the changers' k = 0..49 (more than
    # 5 s before their crossing) less vehicle 4's unpredicted k = 95 (within 5 s of its crossing anyway)
    assert out["anticipation_samples_keep"] == 121 + 3 * 50
    assert out["anticipation_false_alarm_rate"] == pytest.approx(3 / (121 + 3 * 50))
    keeper = _run({3: (lambda k: _center(1), lambda k, y: _path(y))})
    assert keeper["anticipation_false_alarm_rate"] == 0.0 and keeper["anticipation_samples_lane_changes"] == 0
    assert math.isnan(keeper["anticipation_s_median"])


def test_the_sumo_policy_predicts_nothing():
    out = _run(_vehicles(), driver=False)
    assert math.isnan(out["anticipation_s_median"]) and math.isnan(out["anticipation_false_alarm_rate"])
    assert out["anticipation_samples_lane_changes"] == 0 and out["anticipation_s"] == []


def test_params_refuse_a_non_positive_window():
    with pytest.raises(ValueError, match="anticipation"):
        AnticipationParams(0.0, 5.0, 0.0)


def test_a_policy_pools_every_lane_change_and_lane_keeping_sample_of_its_episodes():
    from controller.experiment.report import _pool_anticipation

    a = {"anticipation_s": [0.0, 2.0], "anticipation_samples_keep": 100, "anticipation_false_alarm_rate": 0.1}
    b = {"anticipation_s": [3.0], "anticipation_samples_keep": 300, "anticipation_false_alarm_rate": 0.0}
    sumo = _pool_anticipation([_run(_vehicles(), driver=False)])
    assert _pool_anticipation([a, b]) == {
        "anticipation_s_median": 2.0,  # over the three lane changes, not the median of the episodes' medians
        "anticipation_false_alarm_rate": pytest.approx(10 / 400),
        "anticipation_samples_lane_changes": 3,
        "anticipation_samples_keep": 400,
    }
    assert math.isnan(sumo["anticipation_s_median"]) and math.isnan(sumo["anticipation_false_alarm_rate"])
