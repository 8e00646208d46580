"""The prediction settings sweep's report and rule (controller/experiment/sweep.py, conf/sweep.yaml)."""

import subprocess
import sys

from conftest import ROOT
from omegaconf import OmegaConf

from controller.experiment.sweep import choose, sweep_report


def _policy(speed, collisions=0, gap_violation=0.0, hard_brakes=0):
    return {
        "mean_speed_mps": speed,
        "lane_changes": 1,
        "lane_change_aborts": 0,
        "collisions": collisions,
        "min_gap_m": 10.0,
        "min_ttc_s": 5.0,
        "rear_min_gap_m": 12.0,
        "gap_violation_s": gap_violation,
        "hard_brakes": hard_brakes,
        "solver_fallbacks": 0,
    }


def _run(speeds_ft, speeds_cs, **cs_kw):
    episodes = [
        {
            "flow": "dense",
            "seed": 2001 + i,
            "scenario": None,
            "policies": {"frozen_time": _policy(a), "cslstm": _policy(b, **cs_kw)},
        }
        for i, (a, b) in enumerate(zip(speeds_ft, speeds_cs, strict=True))
    ]
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    summary = {"frozen_time": _policy(mean(speeds_ft)), "cslstm": _policy(mean(speeds_cs), **cs_kw)}
    return {"episodes": episodes, "summary": summary}


def test_the_rule_picks_the_fastest_setting_that_is_no_less_safe_than_frozen_time():
    results = {
        "paper": _run([23.0, 24.0, 25.0], [23.0, 24.0, 25.0], hard_brakes=2),
        "fast_but_collides": _run([23.0, 24.0, 25.0], [25.0, 26.0, 27.0], collisions=1),
        "fast_more_gap_time": _run([23.0, 24.0, 25.0], [24.5, 25.5, 26.5], gap_violation=0.5),
        "fast_short_rear_gap": _run([23.0, 24.0, 25.0], [24.4, 25.4, 26.4]),
        "faster": _run([23.0, 24.0, 25.0], [23.5, 24.4, 25.6], hard_brakes=9),  # hard brakes: reported only
    }
    results["fast_short_rear_gap"]["summary"]["cslstm"]["rear_min_gap_m"] = 8.0
    assert choose(results, None, 10.0) == "faster"
    conf = OmegaConf.create({"reference": "paper", "settings": {k: [] for k in results}})
    data, text = sweep_report(conf, results, missing=["not_run"])
    assert data["chosen"] == "faster" and data["missing"] == ["not_run"]
    own = data["settings"]["faster"]["paired"]["cslstm-frozen_time"]["mean_speed_mps"]
    assert own["n"] == 3 and abs(own["mean"] - 0.5) < 1e-9
    vs_paper = data["settings"]["faster"]["vs_paper"]["cslstm: A-B"]["mean_speed_mps"]
    assert abs(vs_paper["mean"] - 0.5) < 1e-9
    assert "| faster | frozen_time |" in text and "not_run" in text


def test_the_rule_also_minds_the_scenarios():
    traffic = {
        "paper": _run([23.0, 24.0], [23.0, 24.0]),
        "faster": _run([23.0, 24.0], [23.5, 24.5]),
        "fastest": _run([23.0, 24.0], [24.0, 25.0]),
        "more_gap_time_in_events": _run([23.0, 24.0], [24.2, 25.2]),
        "no_scenario_run": _run([23.0, 24.0], [25.0, 26.0]),
    }
    events = {
        "paper": _run([22.0, 22.0], [22.0, 22.0], collisions=1),
        "faster": _run([22.0, 22.0], [22.0, 22.0]),
        "fastest": _run([22.0, 22.0], [22.0, 22.0], collisions=1),
        "more_gap_time_in_events": _run([22.0, 22.0], [22.0, 22.0], gap_violation=0.5),
    }
    for res in events.values():
        res["scenarios"] = {"cut_in": {"summary": res["summary"]}}
    assert choose(traffic, events, 10.0) == "faster"
    conf = OmegaConf.create({"reference": "paper", "settings": {k: [] for k in traffic}})
    data, text = sweep_report(conf, traffic, [], events)
    assert data["chosen"] == "faster" and "| faster | cut_in | cslstm |" in text
    assert data["settings"]["fastest"]["scenarios"]["cut_in"]["summary"]["cslstm"]["collisions"] == 1


def test_the_rule_excludes_a_frozen_time_collision_and_a_nan_and_may_choose_none():
    results = {
        "ft_collides": _run([23.0, 24.0], [24.0, 25.0]),
        "nan_gap_time": _run([23.0, 24.0], [24.5, 25.5], gap_violation=float("nan")),
        "slower": _run([23.0, 24.0], [23.2, 24.2]),
    }
    results["ft_collides"]["summary"]["frozen_time"]["collisions"] = 1
    assert choose(results, None, 10.0) == "slower"
    del results["slower"]
    assert choose(results, None, 10.0) is None


def test_an_unknown_setting_is_a_one_line_error():
    r = subprocess.run(
        [sys.executable, "-m", "controller.experiment.sweep", "--only", "no_such_setting"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "no_such_setting" in r.stderr and "choose from" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
