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


def _conf(names, settings=None):
    return OmegaConf.create(
        {
            "reference": "paper",
            "policies": ["frozen_time", "cslstm"],
            "settings": settings or {k: [] for k in names},
        }
    )


def test_the_rule_picks_each_policys_fastest_safe_setting_of_its_own():
    results = {
        "paper": _run([23.0, 24.0, 25.0], [23.0, 24.0, 25.0], hard_brakes=2),
        "fast_but_collides": _run([23.0, 24.0, 25.0], [25.0, 26.0, 27.0], collisions=1),
        "fast_short_rear_gap": _run([23.0, 24.0, 25.0], [24.4, 25.4, 26.4]),
        "faster": _run([23.1, 24.1, 25.1], [23.5, 24.4, 25.6], hard_brakes=9),
    }
    results["fast_short_rear_gap"]["summary"]["cslstm"]["rear_min_gap_m"] = 8.0
    assert choose(results, None, 10.0, "cslstm") == "faster"
    assert choose(results, None, 10.0, "frozen_time") == "faster"  # its own: +0.1 m/s over the others
    results["faster"]["summary"]["frozen_time"]["collisions"] = 1  # frozen time's fault is its own
    assert choose(results, None, 10.0, "cslstm") == "faster"
    assert choose(results, None, 10.0, "frozen_time") == "paper"  # the first of the equally fast
    settings = {k: [] for k in results} | {"faster": ["prediction.risk=0.1", "prediction=paper"]}
    data, text = sweep_report(_conf(results, settings), results, missing=["not_run"])
    assert data["chosen"] == {"frozen_time": "paper", "cslstm": "faster"} and data["missing"] == ["not_run"]
    assert data["best_overrides"] == ["+policy_settings.cslstm.prediction.risk=0.1"]
    own = data["settings"]["faster"]["paired"]["cslstm-frozen_time"]["mean_speed_mps"]
    assert own["n"] == 3 and abs(own["mean"] - 0.4) < 1e-9
    vs_paper = data["settings"]["faster"]["vs_paper"]["cslstm: A-B"]["mean_speed_mps"]
    assert abs(vs_paper["mean"] - 0.5) < 1e-9
    assert "| faster | frozen_time |" in text and "not_run" in text and "- cslstm: faster" in text


def test_equally_fast_settings_go_to_the_fewer_hard_brakes():
    results = {
        "brakes": _run([23.0, 24.0], [24.0, 25.0], hard_brakes=9),
        "smooth": _run([23.0, 24.0], [23.97, 24.97], hard_brakes=1),
        "slow_smoothest": _run([23.0, 24.0], [23.5, 24.5], hard_brakes=0),
    }
    assert choose(results, None, 10.0, "cslstm") == "smooth"


def test_the_rule_also_minds_the_scenarios():
    traffic = {
        "paper": _run([23.0, 24.0], [23.0, 24.0]),
        "faster": _run([23.0, 24.0], [23.5, 24.5]),
        "fastest": _run([23.0, 24.0], [24.0, 25.0]),
        "no_scenario_run": _run([23.0, 24.0], [25.0, 26.0]),
    }
    events = {
        "paper": _run([22.0, 22.0], [22.0, 22.0], collisions=1),
        "faster": _run([22.0, 22.0], [22.0, 22.0]),
        "fastest": _run([22.0, 22.0], [22.0, 22.0], collisions=1),
    }
    for res in events.values():
        res["scenarios"] = {"cut_in": {"summary": res["summary"]}}
    assert choose(traffic, events, 10.0, "cslstm") == "faster"
    data, text = sweep_report(_conf(traffic), traffic, [], events)
    assert data["chosen"]["cslstm"] == "faster" and "| faster | cut_in | cslstm |" in text
    assert data["settings"]["fastest"]["scenarios"]["cut_in"]["summary"]["cslstm"]["collisions"] == 1


def test_the_rule_excludes_a_nan_rear_gap_and_may_choose_none():
    results = {
        "nan_gap": _run([23.0, 24.0], [24.5, 25.5]),
        "slower": _run([23.0, 24.0], [23.2, 24.2]),
    }
    results["nan_gap"]["summary"]["cslstm"]["rear_min_gap_m"] = float("nan")
    assert choose(results, None, 10.0, "cslstm") == "slower"
    del results["slower"]
    assert choose(results, None, 10.0, "cslstm") is None


def test_an_unknown_setting_is_a_one_line_error():
    r = subprocess.run(
        [sys.executable, "-m", "controller.experiment.sweep", "--only", "no_such_setting"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "no_such_setting" in r.stderr and "choose from" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
