"""Closed loop in real SUMO: a scripted overtaking, short episodes of every policy, bad input."""

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, compose_config

from controller.experiment.setup import episode_setup
from controller.loop.clips import load_clips
from controller.loop.episode import run_episode
from controller.loop.scoring import PredictionScore, score_samples_key
from controller.loop.trace import SAFETY_KEYS
from datagen.scenario import Flow, VehicleType

CKPT = ROOT / "checkpoints" / "cslstm.pt"


@dataclass(frozen=True)
class ScriptedVehicle:
    """A vehicle placed by a test scenario: constant desired speed, never changes lanes
    (``controller.loop.sumo_env.InsertedVehicle``)."""

    id: str
    depart_x: float
    lane: int
    speed: float
    length: float


def _episode(cfg, policy, flow, duration, scripted=(), warmup=5.0):
    return run_episode(episode_setup(cfg, policy, flow, 7, duration=duration, warmup=warmup, scripted=scripted))


def test_ego_overtakes_a_slow_truck_on_the_free_left_lane():
    cfg = compose_config("evaluate", ["duration=25", "ego.depart_lane=0", "perturbations.rate_per_hour=0"])
    empty = Flow("empty", vehs_per_hour=0.0, vtypes=(VehicleType("car", 1.0, {"length": 5.0}),))
    truck = ScriptedVehicle("truck", depart_x=cfg.ego.depart_x + 70.0, lane=0, speed=15.0, length=12.0)
    summary, trace = _episode(cfg, "frozen_time", empty, 25.0, scripted=(truck,))
    assert summary["collisions"] == 0
    assert summary["lane_changes"] >= 1
    assert trace["lane"].max() == 1  # it went left: lane 0 -> 1
    assert (trace["l_sw"] == 1).any()
    assert summary["min_gap_m"] > 10.0  # never closer than 2b to the truck
    assert summary["mean_speed_mps"] > 20.0  # it did not just queue behind the 15 m/s truck


@pytest.mark.parametrize("policy", ["sumo", "frozen_time", "cslstm"])
def test_short_episode_of_each_policy_completes_safely(policy):
    cfg = compose_config("evaluate", ["duration=20", f"checkpoint={CKPT}"])
    flow = Flow.from_config("dense", cfg.flow_defs.dense)
    summary, trace = _episode(cfg, policy, flow, 20.0, warmup=40.0)
    assert len(trace) == 200 and summary["collisions"] == 0
    assert 15.0 < summary["mean_speed_mps"] < 31.0
    assert np.all(trace["y"].between(-9.6, 0.0))
    if policy != "sumo":
        assert summary["solver_fallbacks"] <= 3
        assert summary["step_ms_median"] > 0


def test_evaluate_cli_writes_results_traces_and_plots(tmp_path):
    out = tmp_path / "ev"
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "controller" / "evaluate.py"),
            "flows=[medium]",
            "duration=12",
            f"checkpoint={CKPT}",
            f"out_dir={out}",
            f"dataset_out={tmp_path / 'loop'}",
            "progress=false",
            "hydra.launcher.n_jobs=1",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert set(results["summary"]) == {"sumo", "frozen_time", "cslstm"}
    for pol, s in results["summary"].items():
        assert s["episodes"] == 1 and s["collisions"] == 0, pol
        for key in (
            "mean_speed_mps",
            "distance_m",
            "lane_changes",
            "min_gap_m",
            "min_ttc_s",
            "rms_jerk_mps3",
            "gap_violation_s",
            "solver_fallbacks",
            "decision_fallbacks",
            "decision_fallbacks_not_considered",
            "decision_fallbacks_no_admissible_lane",
            "decision_fallbacks_lp_infeasible",
            "phantom_brakes",
            "prediction_fallbacks",
            "step_ms_median",
            "step_ms_p99",
            "realtime_factor",
            *SAFETY_KEYS,
        ):
            assert key in s
        assert s["time_headway_s_median"] > 0 and s["rear_min_gap_m"] > 0 and s["hard_brakes"] >= 0
        if pol != "sumo":  # the predictor scored in the loop, and frozen time on the same targets
            for h in ("1s", "2s", "3s", "4s", "5s"):
                assert s[f"prediction_samples_{h}"] > 0 and s[f"baseline_prediction_samples_{h}"] > 0
                assert s[f"envelope_samples_{h}"] > 0 and 0 <= s[f"envelope_exceedance_{h}"] <= 1
                for who in ("", "baseline_"):
                    total, lon, lat = (s[f"{who}prediction_rmse_{a}{h}_m"] for a in ("", "lon_", "lat_"))
                    assert np.isfinite([total, lon, lat]).all()
                    assert total == pytest.approx(np.hypot(lon, lat))  # the same samples, split by axis
    ft = results["summary"]["frozen_time"]
    assert ft["prediction_rmse_lon_1s_m"] == pytest.approx(ft["baseline_prediction_rmse_lon_1s_m"])
    paired = results["paired"]
    assert set(paired) == {"cslstm-frozen_time", "frozen_time-sumo"}
    speed = paired["frozen_time-sumo"]["mean_speed_mps"]
    ep = results["episodes"][0]["policies"]
    assert speed["n"] == 1 and speed["mean"] == pytest.approx(
        ep["frozen_time"]["mean_speed_mps"] - ep["sumo"]["mean_speed_mps"]
    )
    assert set(SAFETY_KEYS) <= set(paired["cslstm-frozen_time"])
    assert "paired differences per episode" in res.stdout and "| time_headway_s_median |" in res.stdout
    assert "| cslstm | 5 s |" in res.stdout  # the in-loop prediction table
    # dataset_out: every policy's episode as a dataset in the recorder's format, read by cslstm/data.py
    from cslstm.data import load_batches

    meta = json.loads((tmp_path / "loop" / "meta.json").read_text())
    assert [d["episode"] for d in meta["datasets"]] == [
        f"medium_s1001_{p}" for p in sorted(results["summary"])
    ]
    ds = load_batches(compose_config("train", [f"data.root={tmp_path / 'loop'}"]).data, "train")
    assert len(ds) > 0
    # the ego (perception id 1, the first track) as a vehicle: its rows are where the trace had it
    trace = pd.read_csv(out / "traces.csv")
    ego = ds.traj[(ds.traj[:, 1] == 1) & (ds.traj[:, 0] == 1)]
    assert len(ego)
    xy = trace[(trace["policy"] == sorted(results["summary"])[0])][["y", "x"]].to_numpy()
    for r in ego:
        assert np.min(np.abs(xy - r[3:5]).max(1)) < 0.05
    for png in (
        "fig4_lateral_position.png",
        "fig5_velocity.png",
        "fig6_acceleration.png",
        "fig7_leader_distance.png",
    ):
        assert (out / png).stat().st_size > 1000
    assert (out / "traces.csv").exists()
    assert "| cslstm |" in res.stdout
    clips = load_clips(out / "clips" / "medium_s1001.npz")  # the scenes around every policy's lane changes
    assert set(clips) == {"sumo", "frozen_time", "cslstm"}
    assert len(list(out.glob("lane_changes.*"))) == (len(clips["cslstm"]) > 0)  # animated where there are any


@pytest.mark.parametrize(
    "override, message",
    [
        ("checkpoint=/nonexistent/cslstm.pt", "cslstm.pt"),
        ("flows=[rush]", "unknown flow 'rush'"),
        ("policies=[sumo,oracle]", "unknown policy 'oracle'"),
        ("gui=true", "gui=true needs a display"),
        ("control=xyz", "unknown control=xyz: choose from ['paper', 'time_gap']"),
        ("control=paper,nope", "unknown control=nope"),
        ("report.metrics=[mean_speed_mps,speed]", "unknown metric 'speed' in report.metrics"),
        ("report.pairs=[[cslstm,oracle]]", "report.pairs: ['cslstm', 'oracle'] is not a pair"),
    ],
)
def test_bad_input_refused_before_sumo_starts(tmp_path, override, message):
    out = tmp_path / "never"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "controller" / "evaluate.py"),
            override,
            f"out_dir={out}",
            "progress=false",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
    )
    assert res.returncode != 0
    err = res.stderr.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not (out / "episodes").exists()


def test_corrupt_checkpoint_refused(tmp_path):
    bad = tmp_path / "cslstm.pt"
    bad.write_bytes(b"not a torchscript file")
    bad.with_suffix(".json").write_text(
        Path(CKPT).with_suffix(".json").read_text()
    )  # a valid sidecar beside it
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "controller" / "evaluate.py"),
            f"checkpoint={bad}",
            f"out_dir={tmp_path / 'o'}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert (
        res.returncode != 0
        and f"corrupt checkpoint '{bad}'" in res.stderr
        and res.stderr.strip().count("\n") == 0
    )


def test_prediction_score_compares_with_what_is_seen_later():
    score = PredictionScore((10, 30, 50), dt=0.1)

    def pos(k):
        return {1: np.array([-4.8, 25.0 * k * 0.1]), 2: np.array([-1.6, 100.0 + 20.0 * k * 0.1])}

    for k in range(60):
        score.resolve(k, pos(k) if k < 55 else {1: pos(k)[1]})  # vehicle 2 leaves the perception at 5.5 s
        # vehicle 1 predicted exactly; vehicle 2 predicted 1 m too far ahead and 0.5 m to the left
        pred = {
            1: np.stack([pos(k + j)[1] for j in range(1, 51)]),
            2: np.stack([pos(k + j)[2] + [0.5, 1.0] for j in range(1, 51)]),
        }
        score.add(k, pred)
    out = score.summary()
    # 1 s: 50 resolved steps (10..59) of vehicle 1 and 45 (10..54) of vehicle 2, the latter off
    assert out["prediction_samples_1s"] == 95
    assert out["prediction_rmse_lon_1s_m"] == pytest.approx((45 / 95) ** 0.5)
    assert out["prediction_rmse_lat_1s_m"] == pytest.approx(0.5 * (45 / 95) ** 0.5)
    assert out["prediction_rmse_1s_m"] == pytest.approx((1.25 * 45 / 95) ** 0.5)
    assert out["prediction_samples_3s"] == 55 and out["prediction_rmse_lon_3s_m"] == pytest.approx(
        (25 / 55) ** 0.5
    )
    assert out["prediction_samples_5s"] == 15 and out["prediction_rmse_lon_5s_m"] == pytest.approx(
        (5 / 15) ** 0.5
    )
    assert score_samples_key("baseline_prediction_rmse_lat_5s_m") == "baseline_prediction_samples_5s"
