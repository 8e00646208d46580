"""Your own predictor and planner from files outside the package (examples/), run by the evaluation's job
code beside frozen time on identical traffic and reported like it."""

import math
import sys

import numpy as np
import pytest
from conftest import ROOT, compose_config

from controller.experiment.config import EvaluationError, paired_params, validate
from controller.experiment.job import run_policies, write_episode
from controller.experiment.report import aggregate
from controller.loop.scene import PerceivedScene

CKPT = ROOT / "checkpoints" / "cslstm.pt"
PLUGINS = ["predictor=constant_acceleration", "planner=idm", f"checkpoint={CKPT}"]


def test_constant_acceleration_predicts_braking_to_a_standstill():
    from controller.loop.plugins import load_plugins

    load_plugins({"constant_acceleration": "examples/constant_acceleration.py"})
    from constant_acceleration import ConstantAccelerationPredictor

    dt, a = 0.1, -2.0  # m/s^2
    t = dt * np.arange(31)
    lon = 100.0 + 20.0 * t + 0.5 * a * t**2  # braking from 20 m/s
    hist = np.stack([np.full(31, -4.8), lon], axis=-1)[None]
    scene = PerceivedScene(np.array([1]), np.array([1]), hist)
    pred = ConstantAccelerationPredictor(horizon=100, frame_rate_hz=10, accel_frames=5).predict(scene, [1])
    v_now = 20.0 + a * t[-1]  # 14 m/s: stops 7 s later, after 49 m
    assert pred.positions.shape == (1, 100, 2)
    assert pred.positions[0, 9, 1] == pytest.approx(lon[-1] + v_now * 1.0 + 0.5 * a, abs=0.05)
    assert pred.positions[0, -1, 1] == pytest.approx(lon[-1] + v_now**2 / (2 * -a), abs=0.05)
    assert np.all(np.diff(pred.positions[0, :, 1]) >= 0)  # it does not reverse
    assert np.allclose(pred.positions[0, :, 0], -4.8)


def test_plugins_run_beside_frozen_time_and_are_reported_like_it(tmp_path):
    cfg = compose_config(
        "evaluate",
        [
            *PLUGINS,
            "policies=[frozen_time,constant_acceleration,idm]",
            "report.pairs=[[constant_acceleration,frozen_time],[idm,frozen_time]]",
            "duration=4",
            f"out_dir={tmp_path}",
            "progress=false",
        ],
    )
    validate(cfg)  # the plugins load in this process, as in the evaluation's leader
    assert "constant_acceleration" in sys.modules and "idm_planner" in sys.modules
    results = run_policies(cfg, "light_s7", "light", 7, "none")
    assert set(results) == {"frozen_time", "constant_acceleration", "idm"}
    for policy, r in results.items():
        assert not r.summary.get("failed"), (policy, r.summary)
        assert r.summary["collisions"] == 0 and 15.0 < r.summary["mean_speed_mps"] < 31.0
    ft, ca = results["frozen_time"].summary, results["constant_acceleration"].summary
    assert set(ca) == set(ft)  # the same figures
    for h in ("1s", "2s", "3s"):  # scored in the loop beside frozen time on the very same targets
        assert ca[f"prediction_samples_{h}"] > 0 and ca[f"baseline_prediction_samples_{h}"] > 0
        assert math.isfinite(ca[f"prediction_rmse_{h}_m"])
    # The planner drives: the ego stays in its lane at a speed IDM chose, without predictions or NMPC.
    idm = results["idm"]
    assert idm.summary["lane_changes"] == 0 and idm.summary["solver_fallbacks"] == 0
    assert np.all(np.abs(np.diff(idm.trace["speed"])) < 0.5)
    record = {"flow": "light", "seed": 7, "duration_s": 4.0, "policies": {p: r.summary for p, r in results.items()}}
    assert write_episode(tmp_path, "light_s7", record, results)
    out = aggregate(tmp_path, list(cfg.policies), plots=False, quiet=True, paired=paired_params(cfg))
    assert set(out["summary"]) == set(results)  # results.json: every policy pooled alike
    assert set(out["summary"]["constant_acceleration"]) == set(out["summary"]["frozen_time"])
    assert "constant_acceleration-frozen_time" in out["paired"]  # its pair from the predictor's config file


@pytest.mark.parametrize(
    "override, message",
    [
        ("+plugins.nowhere=examples/nowhere.py", "plugins.nowhere: examples/nowhere.py is not a Python file"),
        ("+plugins.numpy=examples/idm_planner.py", "the module name 'numpy' is taken"),
        ("planners.idm._target_=builtins.dict", "planners.idm: builtins.dict is not a controller.loop.planner.Planner"),
    ],
)
def test_bad_plugin_refused_in_one_line(override, message):
    cfg = compose_config("evaluate", [*PLUGINS, "policies=[constant_acceleration,idm]", override])
    with pytest.raises(EvaluationError, match=message) as err:
        validate(cfg)
    assert "\n" not in str(err.value)
