"""Scripted events near the ego (controller/loop/scenarios.py): the reaction time on hand-built traces,
each event in a short real SUMO episode, identical background traffic between policies, the CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, KeepSlowdowns, compose_config
from hydra.utils import instantiate

from controller.experiment.config import (
    EvaluationError,
    check_group_overrides,
    ego_params,
    evaluation_road,
    make_scenario,
    validate,
)
from controller.experiment.setup import episode_setup
from controller.loop.episode import run_episode
from controller.loop.events import EVENT_KEYS, reaction_time
from controller.loop.params import ReactionParams
from controller.loop.scenarios import Actor
from controller.loop.sumo_env import SumoEpisode
from datagen.perturbations import Perturbations
from datagen.scenario import Flow

PARAMS = ReactionParams(brake_mps2=-1.0, before_s=3.0, after_s=6.0)


def _trace(accel, lane=None, target=None, dt=0.1):
    n = len(accel)
    lane = np.ones(n, int) if lane is None else np.asarray(lane)
    target = lane if target is None else np.asarray(target)
    return pd.DataFrame({"t": np.arange(n) * dt, "accel": accel, "lane": lane, "target_lane": target})


def test_reaction_time_braking_before_and_after_the_reference():
    accel = np.zeros(200)
    accel[80:] = -2.0  # brakes from t = 8.0 s
    assert reaction_time(_trace(accel), 10.0, PARAMS) == ("counted", pytest.approx(-2.0))
    assert reaction_time(_trace(accel), 7.5, PARAMS) == ("counted", pytest.approx(0.5))
    accel[80:] = -0.9  # above the threshold: no reaction
    assert reaction_time(_trace(accel), 10.0, PARAMS) == ("none", pytest.approx(math.nan, nan_ok=True))


def test_reaction_time_a_lane_change_away_counts_and_already_braking_is_excluded():
    lane, target = np.ones(200, int), np.ones(200, int)
    target[115:] = 2  # the decision picks the left lane at t = 11.5 s, the lane follows later
    lane[135:] = 2
    status, rt = reaction_time(_trace(np.zeros(200), lane, target), 10.0, PARAMS)
    assert status == "counted" and rt == pytest.approx(1.5)
    accel = np.full(200, -1.5)  # braking all along: not a reaction to this event
    status, rt = reaction_time(_trace(accel), 10.0, PARAMS)
    assert status == "excluded" and math.isnan(rt)
    target[:] = 2  # already changing lanes at the window's start
    assert reaction_time(_trace(np.zeros(200), lane, target), 10.0, PARAMS)[0] == "excluded"


def _episode(cfg, scenario, policy, duration, slowdowns=None):
    setup = episode_setup(cfg, policy, "medium", 1001, scenario, duration=duration)
    hooks = (KeepSlowdowns(slowdowns),) if slowdowns is not None else ()
    summary, trace = run_episode(setup, hooks)
    return summary, trace, setup.road


def test_a_scripted_vehicle_faster_than_the_speed_limit_departs_and_keeps_its_speed():
    """A leader inserted at the ego's speed above the road's limit (27 vs 25 m/s): SUMO refuses a departure
    speed above limit x speed factor, so the scripted type's speed factor lets it drive at its own."""
    cfg = compose_config("evaluate")
    road = evaluation_road(cfg)
    env = SumoEpisode(
        road,
        Flow.from_config("light", cfg.flow_defs.light),
        1001,
        instantiate(cfg.sumo, extra_args=()),
        Perturbations.from_config(cfg.perturbations),
        ego_params(cfg),
        warmup_time=0.0,
        end_time=30.0,
        context_range=float(cfg.loop.context_range),
        eager_insert=True,
    )
    speed = road.speed_limit + 2.0
    try:
        env.add_scripted([Actor("fast_leader", 300.0, 1, speed, 5.0)])
        for _ in range(20):
            env.step()
        assert env.on_road("fast_leader")
        assert env.vehicle_state("fast_leader")[2] == pytest.approx(speed, abs=0.05)
    finally:
        env.close()


def _events(summary):
    return {e["event"]: e for e in summary["events"]}


def test_cut_in_vehicle_crosses_into_the_egos_lane_with_sumos_lateral_motion():
    cfg = compose_config("evaluate", ["scenario=cut_in", "duration=20"])
    summary, trace, road = _episode(cfg, "cut_in", "sumo", 20.0)
    ev = _events(summary)
    assert {"inserted", "lane change", "drift", "crossed"} <= set(ev), summary["events"]
    t_change, t_cross = ev["lane change"]["t_s"], ev["crossed"]["t_s"]
    # the reaction's onset: its first lateral motion, after the request and before the crossing
    assert t_change < ev["drift"]["t_s"] < t_cross and summary["event_onset_s"] == pytest.approx(ev["drift"]["t_s"])
    ego_lane = int(trace.loc[np.isclose(trace["t"], t_change), "lane"].iloc[0])
    assert ev["lane change"]["to_lane"] == ego_lane and abs(ev["inserted"]["lane"] - ego_lane) == 1
    # SUMO moves it over lanechange.duration (3 s): its center reaches the line about half-way, not at once
    assert 0.8 <= t_cross - t_change <= 2.5
    assert ev["lane change"]["gap_m"] <= cfg.scenario.trigger_gap_m + 1.0
    assert summary["event_reference_s"] == pytest.approx(t_cross)
    assert summary["event_missed"] == 0 and summary["collisions"] == 0
    assert summary["reaction_counted"] + summary["reaction_excluded"] + summary["reaction_none"] == 1
    assert all(k in summary for k in EVENT_KEYS) and math.isfinite(summary["hard_brake_max_mps2"])


def test_leader_brakes_at_about_4_mps2_after_easing_off():
    cfg = compose_config("evaluate", ["scenario=leader_brake", "duration=25"])
    summary, _, _ = _episode(cfg, "leader_brake", "sumo", 25.0)
    ev = _events(summary)
    assert {"leader", "ease off", "brake", "released"} <= set(ev), summary["events"]
    assert ev["brake"]["t_s"] - ev["ease off"]["t_s"] == pytest.approx(cfg.scenario.ease_s, abs=0.05)
    assert ev["released"]["decel_max_mps2"] == pytest.approx(cfg.scenario.brake_decel_mps2, abs=0.3)
    assert ev["released"]["speed_mps"] == pytest.approx(cfg.scenario.brake_to_mps, abs=0.5)
    assert summary["event_reference_s"] == pytest.approx(ev["brake"]["t_s"])


def test_slow_truck_is_inserted_ahead_and_slows_to_its_speed():
    cfg = compose_config("evaluate", ["scenario=slow_truck", "duration=20"])
    summary, _, _ = _episode(cfg, "slow_truck", "sumo", 20.0)
    ev = _events(summary)
    assert {"inserted", "slow"} <= set(ev), summary["events"]
    assert cfg.scenario.ahead_m - 5.0 <= ev["inserted"]["gap_m"] <= 110.0  # inside the perception range
    assert ev["inserted"]["neighbours"] >= 1  # the neighbour lanes are busier than the flow alone
    assert ev["slow"]["speed_mps"] == pytest.approx(cfg.scenario.speed_mps, abs=0.1)
    assert summary["event_reference_s"] == pytest.approx(ev["inserted"]["t_s"])


def test_background_traffic_is_identical_between_policies_in_a_scenario():
    cfg = compose_config("evaluate", ["scenario=cut_in", "duration=15"])
    schedules = {}
    for policy in ("sumo", "frozen_time"):
        got = []
        summary, _, _ = _episode(cfg, "cut_in", policy, 15.0, slowdowns=got)
        assert "lane change" in _events(summary), summary["events"]
        schedules[policy] = got[0]
    a, b = schedules["sumo"], schedules["frozen_time"]
    assert not any(v.startswith("cut_in") for v in a.schedule)  # the scripted car draws no slow-downs
    both = set(a.seen) & set(b.seen)
    assert len(both) > 20
    for vid in both:  # every background vehicle: the same slow-downs while it was on the road under both
        until = min(a.seen[vid][1], b.seen[vid][1])
        sa = [s for s in a.schedule.get(vid, []) if s.time_s <= until]
        sb = [s for s in b.schedule.get(vid, []) if s.time_s <= until]
        assert sa == sb, vid


def test_unknown_scenarios_are_one_line_errors_before_sumo():
    with pytest.raises(EvaluationError, match="unknown scenario=sideswipe"):
        check_group_overrides(["scenario=sideswipe"], ROOT / "conf")
    cfg = compose_config("evaluate", ["scenarios=[cut_in]"])  # no definition under scenario_defs
    with pytest.raises(EvaluationError, match="unknown scenario 'cut_in'"):
        validate(cfg)
    cfg = compose_config("evaluate", ["scenario=cut_in", "scenario.side=up"])
    with pytest.raises(EvaluationError, match="side must be left or right"):
        validate(cfg)


def test_suite_scenarios_sweeps_every_scenario():
    cfg = compose_config("evaluate", ["suite=scenarios"])
    assert list(cfg.scenarios) == ["cut_in", "leader_brake", "slow_truck", "cut_in_traffic", "leader_brake_announced"]
    assert {make_scenario(cfg, n).name for n in cfg.scenarios} == set(cfg.scenarios)
    assert make_scenario(compose_config("evaluate"), "none") is None


def test_cut_in_cli_writes_the_scenario_keys(tmp_path):
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "controller/evaluate.py",
        "scenario=cut_in",
        "flows=[medium]",
        "seeds=[1001]",
        "duration=16",
        "policies=[sumo,frozen_time]",
        f"out_dir={out}",
        "hydra.launcher.n_jobs=1",
        "progress=false",
    ]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    (episode,) = results["episodes"]
    assert episode["scenario"] == "cut_in" and (out / "episodes" / "cut_in_medium_s1001.json").is_file()
    for policy in ("sumo", "frozen_time"):
        s = results["scenarios"]["cut_in"]["summary"][policy]
        assert s == results["summary"][policy]  # one scenario: its summary is the run's
        for key in ("hard_brake_max_mps2", "reaction_counted", "reaction_excluded", "event_missed"):
            assert math.isfinite(float(s[key])), (policy, key, s[key])
        assert s["event_missed"] == 0
        assert any(e["event"] == "crossed" for e in episode["policies"][policy]["events"])
    assert "frozen_time-sumo" in results["scenarios"]["cut_in"]["paired"]


def test_the_mpc_with_lateral_prediction_brakes_before_the_cut_in_crosses_the_line():
    """cut_in under the MPC with the default predicted lanes (frozen time: constant lateral velocity from
    the last frame): the drifting car enters the ego's lane envelope before its center crosses the line,
    so the ego's commanded deceleration passes -1 m/s^2 before the crossing."""
    cfg = compose_config("evaluate", ["scenario=cut_in", "duration=20", "control.scheme=rti"])
    assert cfg.prediction.occupancy == "predicted"
    summary, trace, _ = _episode(cfg, "cut_in", "frozen_time", 20.0)
    t_cross = _events(summary)["crossed"]["t_s"]
    assert summary["reaction_counted"] == 1 and summary["reaction_to_crossing_s"] < 0, summary["events"]
    braking = trace.loc[trace["accel"] < cfg.reaction.brake_mps2, "t"]
    assert len(braking) and braking.iloc[0] < t_cross
    assert summary["collisions"] == 0
    # the paper's occupancy (each vehicle a point in its current lane): no reaction before the crossing
    paper = compose_config("evaluate", ["scenario=cut_in", "duration=20", "control.scheme=rti", "prediction=paper"])
    late, _, _ = _episode(paper, "cut_in", "frozen_time", 20.0)
    assert late["reaction_to_crossing_s"] >= 0 > summary["reaction_to_crossing_s"]
    assert late["min_gap_m"] < summary["min_gap_m"]


@pytest.mark.parametrize("seed", [1003, 1004])
def test_cut_in_traffic_lane_change_is_sumos_own(seed, monkeypatch):
    """The car closing on the slower vehicle changes into the ego's lane ahead of it by SUMO's LC2013 alone:
    no lane change is requested (SumoEpisode.change_lane is never called)."""

    def refuse(*args, **kwargs):
        raise AssertionError("cut_in_traffic requested a lane change")

    monkeypatch.setattr(SumoEpisode, "change_lane", refuse)
    cfg = compose_config("evaluate", ["scenario=cut_in_traffic", "duration=22"])
    setup = episode_setup(cfg, "sumo", "medium", seed, "cut_in_traffic", duration=22.0)
    summary, trace = run_episode(setup, ())
    ev = _events(summary)
    assert {"inserted", "slower vehicle", "drift", "crossed"} <= set(ev), summary["events"]
    assert ev["crossed"]["ego_lane"] == ev["inserted"]["ego_lane"] != ev["inserted"]["lane"]
    assert ev["crossed"]["gap_m"] > 0.0  # ahead of the ego
    # its lateral motion starts before the crossing (t_0 < t_c), and both are recorded
    assert summary["event_onset_s"] == pytest.approx(ev["drift"]["t_s"])
    assert summary["event_reference_s"] == pytest.approx(ev["crossed"]["t_s"])
    assert summary["event_reference_s"] > summary["event_onset_s"]
    assert summary["event_missed"] == 0 and summary["collisions"] == 0
