"""The lane-change clips an episode records (controller/loop/clips.py) and their animation
(controller/experiment/animation.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, compose_config, evaluate_params
from hydra.utils import instantiate
from PIL import Image

from controller.experiment.animation import animate_episode, frame_plan, lane_change_animation
from controller.loop.clips import ClipRecorder, Clips, clips_npz, clips_path, load_clips
from controller.loop.driver import StepInfo
from controller.loop.hooks import StepView
from controller.loop.perception import LaneNeighbours, Neighbour, Observation, Perception
from controller.mpc.vehicle import State

DT = 0.1
HORIZON = 50
CHANGES = {50: (1, 2), 200: (2, 1)}  # step -> (from lane, to lane)
N_STEPS = 260


def _road():
    return evaluate_params("road")


def synthetic_views(road, policy="cslstm"):
    """An ego at 25 m/s that moves from lane 1 to 2 at step 50 and back at step 200, with a leader and a
    follower, both predicted, and an NMPC plan."""
    perception = Perception(evaluate_params("perception"), road, ego_length=5.0)
    lane = 1
    for k in range(N_STEPS):
        lane = CHANGES.get(k, (lane, lane))[1]
        t = k * DT
        x, y = 600.0 + 25.0 * t, float(road.lane_center(lane))
        obs = Observation(
            ids=["lead", "foll", "far"],
            lat=np.array([y, float(road.lane_center(0)), y]),
            lon=np.array([x + 30.0, x - 20.0, x + 90.0]),
            speed=np.array([22.0, 26.0, 25.0]),
            length=np.array([5.0, 12.0, 5.0]),
        )
        lead, foll = perception.vid("lead"), perception.vid("foll")
        nbrs = LaneNeighbours(
            lanes={0: lane},
            leaders={0: Neighbour(lead, x + 30.0, y, 22.0, 5.0, 25.0)},
            followers={0: None},
        )
        steps = np.arange(1, HORIZON + 1) * DT
        predictions = {
            lead: np.column_stack([np.full(HORIZON, y), x + 30.0 + 22.0 * steps]),
            foll: np.column_stack([np.full(HORIZON, obs.lat[1]), x - 20.0 + 26.0 * steps]),
        }
        traj = np.zeros((HORIZON + 1, 6))
        traj[:, State.x] = x + 25.0 * np.arange(HORIZON + 1) * DT
        traj[:, State.y] = y
        driver = SimpleNamespace(
            last_predictions=predictions, last_modes={}, last_control=SimpleNamespace(trajectory=traj)
        )
        decided = k % 10 == 5
        info = StepInfo(costs={-1: 0.5, 0: 0.4, 1: np.inf} if decided else StepInfo().costs, target_lane=lane)
        yield StepView(
            k=k,
            t=t,
            policy=policy,
            x=x,
            y=y,
            yaw=0.0,
            speed=25.0,
            accel=0.0,
            lane=lane,
            obs=obs,
            widths=np.full(3, 1.8),
            perception=perception,
            nbrs=nbrs,
            info=info,
            driver=driver,
            step_ms=0.0,
        )


def record(road, before_s=3.0, after_s=3.0) -> ClipRecorder:
    rec = ClipRecorder(evaluate_params("clips", before_s=before_s, after_s=after_s), dt=DT, horizon=HORIZON)
    for view in synthetic_views(road):
        rec.step(None, view)
    return rec


def test_clips_keep_the_seconds_around_each_lane_change_only():
    road = _road()
    rec = record(road)
    clips = Clips(rec.arrays())
    assert len(clips) == 2
    for c, (step, (a, b)) in enumerate(CHANGES.items()):
        frames = clips.frames(c)
        assert len(frames) == 30 + 1 + 30  # 3 s before, the step of the change, 3 s after
        np.testing.assert_allclose([f.t for f in frames], (step + np.arange(-30, 31)) * DT)
        np.testing.assert_allclose(clips.changes(c), [[step * DT, a, b]])
        assert frames[0].lane == a and frames[-1].lane == b
        f = frames[30]
        assert set(f.forecast_ids) == {1, 2} and f.forecasts.shape == (2, 10, 2)  # every 0.5 s, to 5 s
        lead = int(np.flatnonzero(f.forecast_ids == 1)[0])
        np.testing.assert_allclose(f.forecasts[lead, -1], [f.ego[0] + 30.0 + 22.0 * 5.0, f.ego[1]], atol=1e-3)
        np.testing.assert_allclose(f.plan[:, 1], f.ego[1])
        assert f.leaders.tolist() == [-1, 1, -1]
    # Nothing else is kept: the frames between the clips went through the ring buffer only.
    assert len(clips.a["t"]) == 2 * 61 and len(rec._buffer) == N_STEPS - 1 - (200 + 30)


def test_a_second_change_within_a_clip_extends_it():
    road = _road()
    rec = record(road, after_s=16.0)  # the second change (15 s later) falls into the first clip
    clips = Clips(rec.arrays())
    assert len(clips) == 1
    np.testing.assert_allclose(clips.changes(0), [[5.0, 1, 2], [20.0, 2, 1]])
    frames = clips.frames(0)
    assert len(frames) == N_STEPS - 20  # from 3 s before the first change to the episode's end
    assert frames[0].t == pytest.approx(2.0) and frames[-1].t == pytest.approx((N_STEPS - 1) * DT)


def test_clips_survive_the_episode_file(tmp_path):
    road = _road()
    arrays = record(road).arrays()
    path = clips_path(tmp_path, "dense_s1")
    path.parent.mkdir()
    path.write_bytes(
        clips_npz({"cslstm": arrays, "sumo": ClipRecorder(evaluate_params("clips"), DT, 50).arrays()})
    )
    back = load_clips(path)
    assert set(back) == {"cslstm", "sumo"} and len(back["sumo"]) == 0
    for k, v in arrays.items():
        np.testing.assert_array_equal(back["cslstm"].a[k], v)


def test_animation_has_one_frame_per_stride_of_every_clip(tmp_path):
    road = _road()
    clips = Clips(record(road).arrays())
    params = instantiate(compose_config("evaluate").animation, format="gif")
    plan = frame_plan(clips, params.frame_stride)
    assert len(plan) == 2 * 31  # 61 frames per clip, every 2nd
    path = lane_change_animation(clips, tmp_path / "lc.gif", road, (5.0, 1.8), params, "synthetic")
    with Image.open(path) as im:
        assert im.n_frames == len(plan)
        assert im.info["duration"] == pytest.approx(1000 * DT * params.frame_stride)  # real time
        im.seek(len(plan) // 4)
        frame = np.asarray(im.convert("RGB"))
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20  # drawn, not blank
    one = lane_change_animation(clips, tmp_path / "one.gif", road, (5.0, 1.8), params, "x", max_clips=1)
    with Image.open(one) as im:
        assert im.n_frames == 31


def test_animate_episode_picks_the_policy_and_skips_episodes_without_lane_changes(tmp_path):
    road = _road()
    params = instantiate(compose_config("evaluate").animation, format="gif", policy="cslstm")
    none = ClipRecorder(evaluate_params("clips"), DT, HORIZON).arrays()
    path = clips_path(tmp_path, "ep")
    path.parent.mkdir()
    path.write_bytes(clips_npz({"sumo": none, "frozen_time": record(road).arrays()}))
    out = animate_episode(tmp_path, "ep", road, (5.0, 1.8), params, max_clips=1)  # cslstm absent: frozen_time
    assert out == tmp_path / "lane_changes.gif" and out.stat().st_size > 1000
    path.write_bytes(clips_npz({"cslstm": none}))
    assert animate_episode(tmp_path, "ep", road, (5.0, 1.8), params, tmp_path / "no.gif") is None
    assert not (tmp_path / "no.gif").exists()
    assert animate_episode(tmp_path, "missing", road, (5.0, 1.8), params) is None


@pytest.mark.parametrize(
    "override, message",
    [
        ("animation.format=webm", "animation.format must be auto, gif or mp4, got 'webm'"),
        ("animation.frame_stride=0", "animation: need frame_stride >= 1"),
        ("clips.before_s=-1", "clips: need before_s >= 0, after_s >= 0 and forecast_stride >= 1"),
        ("gui_delay_ms=-5", "gui: need gui_delay_ms >= 0"),
    ],
)
def test_bad_animation_clip_and_gui_values_are_refused_before_sumo_starts(tmp_path, override, message):
    out = tmp_path / "never"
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
    )
    err = res.stderr.strip()
    assert res.returncode != 0 and err.count("\n") == 0 and message in err, err
    assert not (out / "episodes").exists()


def test_a_new_run_removes_the_earlier_runs_clips_and_animation(tmp_path):
    import controller.experiment.config  # noqa: F401 - registers the resolvers the config uses
    from controller.experiment.run import RUN_FILE, config_digest, read_run, remove_outputs

    (tmp_path / RUN_FILE).write_text(
        json.dumps(
            dict(run_id="r", config_digest="d", attempt=1, pid=1, host="h", started="", episodes=["a", "b"])
            | {"policies": ["sumo"]}
        )
    )
    for name in ("a", "b"):
        p = clips_path(tmp_path, name)
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(b"npz")
    (tmp_path / "lane_changes.gif").write_bytes(b"gif")
    (tmp_path / "notes.txt").write_text("not the run's")
    assert remove_outputs(tmp_path, keep=None, previous=read_run(tmp_path)) == 3
    assert not list((tmp_path / "clips").iterdir()) and not (tmp_path / "lane_changes.gif").exists()
    assert (tmp_path / "notes.txt").exists()
    # What is drawn and how sumo-gui plays changes no result: a resume may change it.
    base = config_digest(compose_config("evaluate"))
    shown = ["gui_delay_ms=0", "gui_keep_open=true", "gui_view.view_width_m=90", "animation.frame_stride=3"]
    assert config_digest(compose_config("evaluate", shown)) == base
    assert config_digest(compose_config("evaluate", ["clips.after_s=5"])) != base  # what the clips files hold


def test_each_drawn_frame_shows_the_last_decision_also_one_between_drawn_frames():
    clips = Clips(record(_road()).arrays())
    frames = clips.frames(0)
    plan = frame_plan(clips, stride=3, max_clips=1)
    assert [f.t for _, f, _ in plan] == [f.t for f in frames[::3]]
    for _, f, decision in plan:
        i = next(i for i, g in enumerate(frames) if g.t == f.t)
        taken = [g for g in frames[: i + 1] if np.isfinite(g.costs).any()]  # steps 5, 15, ... decide
        if not taken:
            assert decision is None
        else:  # the lane it was taken in (the ego changes lanes at step 50) and its costs
            assert decision[0] == taken[-1].lane and np.array_equal(decision[1], taken[-1].costs)
    # Just after the change the costs are still those decided in the old lane (its offsets are from there).
    assert any(d is not None and d[0] != f.lane for _, f, d in plan)
