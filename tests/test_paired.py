"""Paired statistics of two policies on identical traffic (controller/experiment/paired.py)."""

import math

import numpy as np
import pytest
from conftest import compose_config
from scipy import stats

import controller.experiment.config as config
from controller.experiment.paired import paired_differences, paired_section, paired_statistic, paired_table

PARAMS = config.paired_params(compose_config("evaluate"))


def _episodes(values_a, values_b, metric="mean_speed_mps"):
    return [
        {"flow": "dense", "seed": 1000 + i, "policies": {"a": {metric: va}, "b": {metric: vb}}}
        for i, (va, vb) in enumerate(zip(values_a, values_b, strict=True))
    ]


def test_config_pairs_cslstm_with_frozen_time_and_frozen_time_with_sumo():
    assert PARAMS.pairs == (("cslstm", "frozen_time"), ("frozen_time", "sumo"))
    assert PARAMS.ci_key == "ci95" and PARAMS.metrics is None


def test_differences_are_per_episode_and_skip_failed_and_non_finite():
    eps = _episodes([26.0, 25.0, 24.0, math.inf], [25.5, 25.0, 24.5, 20.0])
    eps.append({"flow": "x", "seed": 1, "policies": {"a": {"failed": True}, "b": {"mean_speed_mps": 1.0}}})
    np.testing.assert_allclose(paired_differences(eps, "a", "b", "mean_speed_mps"), [0.5, 0.0, -0.5])


def test_statistic_matches_scipy_and_is_reproducible():
    rng = np.random.default_rng(3)
    d = rng.normal(0.1, 0.3, 24)
    s1, s2 = paired_statistic(d, PARAMS), paired_statistic(d, PARAMS)
    assert s1 == s2  # fixed random_state: the same interval every run
    assert s1["mean"] == pytest.approx(d.mean()) and s1["n"] == 24
    assert s1["p_wilcoxon"] == pytest.approx(stats.wilcoxon(d).pvalue)
    lo, hi = s1["ci95"]
    assert lo < d.mean() < hi and hi - lo < 4 * d.std() / np.sqrt(24)  # about +-2 standard errors


def test_statistic_edge_cases():
    zeros = paired_statistic(np.zeros(6), PARAMS)
    assert zeros == {"mean": 0.0, "ci95": [0.0, 0.0], "n": 6, "p_wilcoxon": 1.0}
    same = paired_statistic(np.full(5, 2.0), PARAMS)
    assert same["ci95"] == [2.0, 2.0] and 0 < same["p_wilcoxon"] < 1
    one = paired_statistic(np.array([1.5]), PARAMS)
    assert one["mean"] == 1.5 and one["n"] == 1 and math.isnan(one["p_wilcoxon"])
    assert all(math.isnan(x) for x in one["ci95"])
    tied = paired_statistic(np.array([0.0, 0.0, 0.0, 0.0, 1.0]), PARAMS)  # BCa undefined: percentile
    assert all(math.isfinite(x) for x in tied["ci95"]) and tied["ci95"][0] <= 0.2 <= tied["ci95"][1]


def test_section_covers_every_metric_of_the_configured_pairs():
    eps = [
        {
            "flow": "dense",
            "seed": s,
            "policies": {
                "cslstm": {"mean_speed_mps": 26.0 + 0.1 * s, "lane_changes": 3, "travel_s": 29.9},
                "frozen_time": {"mean_speed_mps": 26.0, "lane_changes": 3, "travel_s": 29.9},
                "sumo": {"mean_speed_mps": 24.0, "lane_changes": 1, "travel_s": 29.9},
            },
        }
        for s in range(4)
    ]
    sec = paired_section(eps, ["sumo", "frozen_time", "cslstm"], PARAMS)
    assert set(sec) == {"cslstm-frozen_time", "frozen_time-sumo"}
    assert set(sec["cslstm-frozen_time"]) == {"mean_speed_mps", "lane_changes"}  # not bookkeeping
    assert sec["cslstm-frozen_time"]["mean_speed_mps"]["mean"] == pytest.approx(0.15)
    assert sec["frozen_time-sumo"]["lane_changes"]["ci95"] == [2.0, 2.0]
    assert "cslstm-frozen_time" not in paired_section(eps, ["sumo", "frozen_time"], PARAMS)
    table = paired_table(sec)
    assert "| mean_speed_mps | +0.150 [" in table and "n 4" in table


def test_two_runs_are_compared_per_policy_on_their_shared_episodes(tmp_path):
    import json

    from controller.experiment.paired import compare_runs, main

    def run(speeds: dict) -> dict:
        eps = [
            {"flow": f, "seed": s, "policies": {"cslstm": {"mean_speed_mps": v, "lane_changes": 1}}}
            for (f, s), v in speeds.items()
        ]
        return {"summary": {"cslstm": {}}, "episodes": eps}

    a = run({("dense", 1): 25.0, ("dense", 2): 24.0, ("mixed", 1): 23.0})
    b = run({("dense", 1): 24.5, ("dense", 2): 24.0, ("light", 9): 30.0})  # shares two episodes with a
    out = compare_runs(a, b, PARAMS)
    speed = out["cslstm: A-B"]["mean_speed_mps"]
    assert speed["n"] == 2 and speed["mean"] == pytest.approx(0.25)
    assert out["cslstm: A-B"]["lane_changes"]["mean"] == 0.0
    for name, r in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    main([str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(tmp_path / "ab.json")])
    assert json.loads((tmp_path / "ab.json").read_text())["cslstm: A-B"]["mean_speed_mps"]["n"] == 2
    with pytest.raises(SystemExit, match="cannot read results"):
        main([str(tmp_path / "a"), str(tmp_path / "missing")])
