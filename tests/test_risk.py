"""Metrics that judge the ego's braking and the MPC's envelopes against the real traffic
(controller/loop/risk.py), the decision's fallback reasons in the trace (controller/loop/trace.py) and
the reaction time from the event's onset (controller/loop/events.py), on hand-built traces and views."""

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from conftest import evaluate_params

from controller.loop.events import event_summary
from controller.loop.lanes import LaneEnvelope
from controller.loop.params import ReactionParams
from controller.loop.perception import Observation
from controller.loop.risk import EnvelopeExceedance, PhantomBrakes, Truth, exceeds, phantom_steps
from controller.loop.scenarios import EventScript
from controller.loop.trace import decision_fallbacks

ROAD = evaluate_params("road")
LOOP = evaluate_params("loop")
DT, EGO_LEN, V = 0.1, 5.0, 25.0
LANE = 1
H = int(round(LOOP.phantom_horizon_s / DT))


def _truth(lon, lane=LANE, length=5.0):
    """One vehicle (or none: ``lon`` None) at front bumper ``lon`` in the center of ``lane``."""
    if lon is None:
        return Truth([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
    y = float(ROAD.lane_center(lane))
    return Truth(["car"], np.array([y]), np.array([lon]), np.array([length]), np.array([1.8]))


def _phantoms(accel, leader_lon, lane=LANE):
    n = len(accel)
    x = 100.0 + V * DT * np.arange(n)
    truth = [_truth(None if lon is None else lon, lane) for lon in leader_lon]
    return phantom_steps(
        x,
        np.full(n, V),
        np.asarray(accel, float),
        np.full(n, LANE),
        np.full(n, LANE),
        truth,
        ROAD,
        EGO_LEN,
        LOOP.min_gap,
        LOOP.phantom_brake_mps2,
        H,
        DT,
    )


def _spells(flags):
    return int(np.count_nonzero(flags & ~np.r_[False, flags[:-1]]))


def test_braking_with_an_empty_lane_is_a_phantom_and_behind_a_braking_leader_is_not():
    n = 100
    accel = np.zeros(n)
    accel[20:35] = -4.5  # one hard braking spell
    empty = _phantoms(accel, [None] * n)
    assert _spells(empty) == 1 and empty[20:35].all() and not empty[:20].any()
    # a real leader 30 m ahead braking at 6 m/s^2 from k = 20: the ego at its speed would be within 2b
    t = np.arange(n) * DT
    rear0 = 100.0 + 30.0
    lead = [
        rear0 + V * ti if ti < 2.0 else rear0 + V * ti - 3.0 * (ti - 2.0) ** 2 for ti in t
    ]  # front bumper = rear + its length
    behind_leader = _phantoms(accel, [x + 5.0 for x in lead])
    assert not behind_leader.any()
    # the same leader at a constant speed: 30 m ahead all along, the braking was for nothing
    steady = _phantoms(accel, [rear0 + V * ti + 5.0 for ti in t])
    assert _spells(steady) == 1
    # a car in the neighbour lane (not the ego's, not its target) does not justify the braking
    assert _spells(_phantoms(accel, [x + 5.0 for x in lead], lane=LANE + 1)) == 1
    # a braking above the threshold is not judged; one whose 3 s run past the episode's end neither
    assert not _phantoms(np.full(n, -1.0), [None] * n).any()
    late = np.zeros(n)
    late[n - 10 :] = -4.5
    assert not _phantoms(late, [None] * n).any()


def test_the_phantom_hook_counts_the_mpcs_command_and_the_target_lanes_vehicles():
    hook = PhantomBrakes(ROAD, DT, EGO_LEN, LOOP.min_gap, LOOP.phantom_brake_mps2, LOOP.phantom_horizon_s)
    n = 60
    y_target = float(ROAD.lane_center(LANE + 1))
    for k in range(n):
        x = 100.0 + V * DT * k
        # a car beside the ego in the target lane, at the ego's speed: it keeps within 2b (overlapping)
        obs = Observation(["car"], np.array([y_target]), np.array([x + 2.0]), np.full(1, V), np.full(1, 5.0))
        driver = SimpleNamespace(u_prev=np.array([-3.0 if 10 <= k < 20 else 0.0, 0.0]))
        view = SimpleNamespace(
            driver=driver,
            x=x,
            speed=V,
            accel=0.0,
            lane=LANE,
            info=SimpleNamespace(target_lane=LANE + 1),
            obs=obs,
            widths=np.full(1, 1.8),
        )
        hook.step(None, view)
    assert hook.summary() == {"phantom_brakes": 0}
    hook.rows = [(x, v, a, lane, lane) for x, v, a, lane, _ in hook.rows]  # the same, kept in the lane
    assert hook.summary() == {"phantom_brakes": 1}


def _envelope(lead_rear, foll_front, n=51):
    return LaneEnvelope(
        LANE,
        np.full(n, lead_rear, float),
        np.full(n, 1, np.int64),
        np.full(n, foll_front, float),
        np.full(n, V),
        np.full(n, 2, np.int64),
    )


def test_exceeds_compares_the_real_vehicle_with_the_envelope():
    tr = _truth(160.0)  # rear at 155 m
    assert exceeds(150.0, tr, {"car"}, ROAD, LANE, leader=True) is False
    assert exceeds(157.0, tr, {"car"}, ROAD, LANE, leader=True) is True
    assert exceeds(math.nan, tr, {"car"}, ROAD, LANE, leader=True) is True  # it had no leader there
    assert exceeds(150.0, tr, set(), ROAD, LANE, leader=True) is None  # not a vehicle it knew of
    assert exceeds(150.0, tr, {"car"}, ROAD, LANE + 1, leader=True) is None  # not in that lane
    assert exceeds(158.0, tr, {"car"}, ROAD, LANE, leader=False) is True  # a follower ahead of its envelope
    assert exceeds(161.0, tr, {"car"}, ROAD, LANE, leader=False) is False


def test_envelope_exceedance_on_a_hand_built_episode():
    """A leader the envelope holds at a constant 20 m/s while it really drives at 22 m/s (never closer:
    no exceedance), then one it holds at 22 m/s that really brakes (closer than its envelope from some
    horizon on)."""
    hook = EnvelopeExceedance(ROAD, (10, 50), DT)
    y = float(ROAD.lane_center(LANE))
    horizon = np.arange(51) * DT
    for k in range(120):
        t = k * DT
        ego_x = 100.0 + V * t
        real_front = 140.0 + 22.0 * t - (0.0 if k < 60 else 2.0 * (t - 6.0) ** 2)
        members = [0, 1]
        lanes = np.array([LANE, LANE])
        lon = np.array([ego_x, real_front])
        speed_env = 20.0 if k < 60 else 22.0
        env = _envelope(0.0, math.nan)
        env.leader_rear = real_front - 5.0 + speed_env * horizon
        driver = SimpleNamespace(last_envelopes={LANE: env})
        perception = SimpleNamespace(
            scene_members=lambda m=members, la=lanes, lo=lon: (m, la, None, lo, None, None)
        )
        obs = Observation(["lead"], np.array([y]), np.array([real_front]), np.full(1, 22.0), np.full(1, 5.0))
        view = SimpleNamespace(
            k=k,
            driver=driver,
            perception=perception,
            obs=obs,
            widths=np.full(1, 1.8),
            sumo_ids=lambda: {1: "lead"},
        )
        hook.step(None, view)
    s = hook.summary()
    # 1 s: envelopes made at k = 0..109 resolved; those at k >= 60 hold 22 m/s while it brakes: exceeded
    assert s["envelope_samples_1s"] == 110 and s["envelope_samples_5s"] == 70
    made_1s = np.arange(110)
    t = made_1s * DT
    real = lambda tt: 140.0 + 22.0 * tt - np.where(tt < 6.0, 0.0, 2.0 * (tt - 6.0) ** 2)  # noqa: E731
    env_1s = real(t) - 5.0 + np.where(made_1s < 60, 20.0, 22.0) * 1.0
    expected = np.mean(real(t + 1.0) - 5.0 < env_1s - 1e-9)
    assert s["envelope_exceedance_1s"] == pytest.approx(expected) and 0 < expected < 1
    assert s["envelope_exceedance_5s"] > 0  # the braking leader is behind its 5 s envelope


def test_decision_fallbacks_by_reason():
    trace = pd.DataFrame(
        {
            "decision_fallback": [False, True, True, True, False, True],
            "decision_fallback_reason": [
                "",
                "not_considered",
                "lp_infeasible",
                "not_considered",
                "",
                "no_admissible_lane",
            ],
        }
    )
    assert decision_fallbacks(trace) == {
        "decision_fallbacks": 4,
        "decision_fallbacks_not_considered": 2,
        "decision_fallbacks_no_admissible_lane": 1,
        "decision_fallbacks_lp_infeasible": 1,
    }


class _Script(EventScript):
    """A cut-in's log: its first lateral motion at 6.0 s, its line crossing at 7.5 s."""

    def __init__(self):
        self.log, self.reference_s, self.onset_s = [], 7.5, 5.0

    @property
    def reaction_onset_s(self):
        return 6.0

    @property
    def crossing_s(self):
        return self.reference_s


def test_reaction_is_referenced_to_the_onset_and_to_the_crossing():
    t = np.arange(200) * DT
    accel = np.where(t >= 6.5, -1.5, 0.0)  # the ego brakes 0.5 s after the drift starts, 1 s before crossing
    trace = pd.DataFrame({"t": t, "accel": accel, "lane": 1, "target_lane": 1})
    params = ReactionParams(brake_mps2=-1.0, before_s=3.0, after_s=6.0)
    s = event_summary(trace, _Script(), params)
    assert s["reaction_time_s"] == pytest.approx(0.5) and s["reaction_counted"] == 1
    assert s["reaction_to_crossing_s"] == pytest.approx(-1.0)
    assert s["event_onset_s"] == 6.0 and s["event_reference_s"] == 7.5
