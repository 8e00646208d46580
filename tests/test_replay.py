"""The closed loop in replayed traffic (traffic=replay): the human policy reproduces its log in SUMO, a
recorded vehicle driving into the ego is the log's collision (non_reactive) and brakes for it once handed
to SUMO (reactive), bad input is refused in one line."""

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, compose_config
from raw_formats import (
    HighdRecording,
    HighdVehicle,
    NgsimVehicle,
    ngsim_rows,
    synthetic_highd_recording,
    write_highd,
    write_ngsim,
)

from controller.experiment.replay import replay_take_overs, take_over_of
from controller.experiment.setup import episode_setup
from controller.loop.episode import run_episode
from controller.loop.hooks import EpisodeHook
from controller.replay.attribution import CollisionAttribution

RATE = 25  # Hz, highD's


def _cfg(raw, *extra):
    return compose_config("evaluate", ["traffic=replay", "source=highd", f"raw_dir={raw}", *extra])


class Placement(EpisodeHook):
    """After each SUMO step: the ego's position and every replayed vehicle's, against their logs."""

    def __init__(self) -> None:
        self.ego_err, self.others_err, self.others = [], [], 0

    def stepped(self, env, view) -> None:
        truth = env.ego_truth()
        lon, lat = env.ego_track.at(env.frame)
        self.ego_err.append(max(abs(truth.lon - lon), abs(truth.lat - lat)))
        for vid in env.on_log:
            x, y = env.api.vehicle.getPosition(vid)
            lx, ly = env.log.tracks[vid].at(env.frame)
            self.others_err.append(max(abs(x - lx), abs(y - ly)))
            self.others += 1


def test_human_policy_reproduces_the_log(tmp_path):
    write_highd(tmp_path, synthetic_highd_recording(duration_s=25.0, seed=3))
    cfg = _cfg(tmp_path, "traffic.max_egos=1")
    logs, overs = replay_take_overs(cfg)
    assert [log.name for log in logs] == ["highd01-upper", "highd01-lower"] and len(overs) == 2
    log, over = take_over_of(cfg, overs[1].name)
    assert log.road.n_lanes == 3 and np.allclose(np.diff(log.road.markings), [3.9, 3.7, 3.8], atol=0.01)
    placement = Placement()
    summary, trace = run_episode(episode_setup(cfg, "human", over.name, 0), (placement,))
    track = log.tracks[over.vid]
    assert len(trace) == min(1200, track.last - over.frame) > 50
    logged = np.array([track.at(over.frame + k) for k in range(len(trace))])
    assert np.abs(trace[["x", "y"]].to_numpy() - logged).max() <= 0.01  # the trace is the log
    assert max(placement.ego_err) <= 0.01  # and SUMO has the ego there, every frame
    assert placement.others > 100 and max(placement.others_err) <= 0.01  # the other vehicles too


def test_ngsim_period_replays_on_lanes_of_its_widths(tmp_path):
    """An NGSIM text file (feet): five lanes of 12 ft from the rows' Local_X, the human on its log."""
    vehicles = []
    for i in range(10):
        lane, n = 1 + i % 5, 160
        y = 20.0 + (40.0 + i) * np.arange(n) / 10.0 + 15.0 * (i % 2)
        x = (lane - 0.5) * 12.0 + 0.2 * np.sin(np.arange(n) / 7.0)
        vehicles.append(NgsimVehicle(i + 1, 1 + 12 * i + np.arange(n), x, y, np.full(n, lane)))
    write_ngsim(tmp_path / "trajectories-0750am-0805am.txt", ngsim_rows(vehicles))
    cfg = compose_config(
        "evaluate", ["traffic=replay", "source=ngsim", f"raw_dir={tmp_path}", "traffic.ego=3"]
    )
    (over,) = replay_take_overs(cfg)[1]
    log, _ = take_over_of(cfg, over.name)
    assert log.name == "ngsim1-us101-0750-0805" and log.road.n_lanes == 5
    assert np.allclose(log.road.lane_widths, 12 * 0.3048, atol=0.05)
    placement = Placement()
    summary, trace = run_episode(episode_setup(cfg, "human", over.name, 0), (placement,))
    assert len(trace) == log.tracks["3"].last - over.frame
    assert max(placement.ego_err) <= 0.01 and placement.others > 0 and max(placement.others_err) <= 0.01
    assert trace["lane"].eq(2).all()  # NGSIM's lane 3 of 5 (1 the leftmost) is the middle, index 2
    summary, _ = run_episode(episode_setup(cfg, "sumo", over.name, 0))
    assert summary["collisions"] == 0 and summary["mean_speed_mps"] > 10


def _rear_end_recording() -> HighdRecording:
    """The lower half: the taken-over vehicle 1 at 30 m/s in the middle lane, vehicle 2 starting 60 m
    behind it at 38 m/s in the same lane (it drives through it in the log), vehicle 3 30 m ahead on the
    left lane."""
    frames = 1 + np.arange(12 * RATE)
    t = (frames - 1) / RATE
    yc = (23.90 + 27.60) / 2
    return HighdRecording(
        1,
        [
            HighdVehicle(1, frames, 60.0 + 30.0 * t - 4.5, yc - 0.9, 2),
            HighdVehicle(2, frames, 38.0 * t - 4.5, yc - 0.9, 2),
            HighdVehicle(3, frames, 90.0 + 30.0 * t - 4.5, (20.10 + 23.90) / 2 - 0.9, 2),
        ],
    )


@pytest.mark.parametrize("mode", ["non_reactive", "reactive"])
def test_recorded_vehicle_driving_into_the_ego(tmp_path, mode):
    """The ego (SUMO's driver at 27 m/s, slower than its log) is caught up by vehicle 2: placed from the
    log it drives into the ego (the log's collision, not the ego's); handed to SUMO it brakes for it."""
    write_highd(tmp_path, _rear_end_recording())
    cfg = _cfg(tmp_path, "traffic.ego=1", f"traffic.mode={mode}", "duration=7")
    (over,) = replay_take_overs(cfg)[1]
    setup = episode_setup(cfg, "sumo", over.name, 0)
    whose = CollisionAttribution(setup.ego.length, setup.ego.width, 3.0, setup.sumo.step_length)
    handed = []

    class Handed(EpisodeHook):
        def stepped(self, env, view):
            handed.append(set(env.handed))

    summary, trace = run_episode(setup, (whose, Handed()))
    counts = whose.summary()
    if mode == "non_reactive":
        assert summary["collisions"] >= 1
        assert counts == {"collisions_by_ego": 0, "collisions_by_log": 1}
        assert not handed[-1]
    else:
        assert "2" in handed[-1] and "3" not in handed[-1]  # behind the ego: SUMO's; ahead: the log's
        assert summary["collisions"] == 0 and counts == {"collisions_by_ego": 0, "collisions_by_log": 0}
        assert trace["follower_gap"].min() > 0


def test_unknown_ego_refused_in_one_line_nothing_written(tmp_path):
    raw, out = tmp_path / "raw", tmp_path / "never"
    write_highd(raw, _rear_end_recording())
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "controller" / "evaluate.py"),
            "traffic=replay",
            "source=highd",
            f"raw_dir={raw}",
            "traffic.ego=999",
            f"out_dir={out}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
    )
    err = res.stderr.strip()
    assert res.returncode != 0 and err.count("\n") == 0, err
    assert "traffic.ego=999: no vehicle 999 in the recording(s) ['highd01-lower']" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["source=highd", "raw_dir=EMPTY"], "holds no highD recording"),
        (["source=ngsim", "raw_dir=EMPTY"], "holds no NGSIM trajectory file"),
        (["source=highd"], "traffic=replay source=highd needs raw_dir=DIR"),
        (["raw_dir=RAW"], "traffic=replay needs source=highd or source=ngsim"),
        (["source=highd", "raw_dir=RAW", "traffic.mode=replayed"], "traffic.mode=replayed: choose from"),
        (
            ["source=highd", "raw_dir=RAW", "traffic.take_over_s=1"],
            "traffic.take_over_s=1 s: the perception needs",
        ),
        (["source=highd", "raw_dir=RAW", "scenario=cut_in"], "traffic=replay plays the recording as it is"),
        (["source=highd", "raw_dir=RAW", "dataset_out=/tmp/x"], "dataset_out is not available with traffic=replay"),
    ],
)
def test_bad_replay_input_refused_in_one_line(tmp_path, overrides, message):
    from controller.experiment.config import EvaluationError
    from controller.experiment.replay import check_replay

    raw, empty = tmp_path / "raw", tmp_path / "empty"
    empty.mkdir()
    write_highd(raw, _rear_end_recording())
    overrides = [o.replace("EMPTY", str(empty)).replace("RAW", str(raw)) for o in overrides]
    cfg = compose_config("evaluate", ["traffic=replay", *overrides])
    with pytest.raises(EvaluationError) as exc:
        check_replay(cfg)
    assert message in str(exc.value) and "\n" not in str(exc.value), exc.value
