"""The closed loop as a Gymnasium environment: Gymnasium's own checks, the actions executed by the NMPC,
and the paper's MPC through it as a baseline."""

import json

import numpy as np
import pytest
from conftest import ROOT

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from controller.gym_env import ENV_ID, LaneChangeEnv, MetaAction  # noqa: E402

CKPT = ROOT / "checkpoints" / "cslstm.pt"
SHORT = ["control.codegen=false", f"checkpoint={CKPT}"]
"""The NMPC per target speed uncompiled (each speed is its own NLP)."""


@pytest.fixture(scope="module")
def light_env():
    """6 s Gymnasium episodes in light traffic (one env: its NMPCs built once for the tests here)."""
    env = gym.make(ENV_ID, overrides=[*SHORT, "duration=6", "gym.flow=light", "gym.warmup_s=5"]).unwrapped
    yield env
    env.close()


def test_check_env_passes(light_env):
    check_env(light_env, skip_render_check=True)


def test_actions_change_lane_and_reference_speed_through_the_nmpc(light_env):
    env = light_env
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs) and obs[0, 0] == 1.0  # the ego's row
    lane0 = env.episode.driver.target_lane
    _, _, _, _, info = env.step(MetaAction.LANE_LEFT)
    assert info["l_sw"] == 1 and info["target_lane"] == lane0 + 1  # the decision's place taken
    _, _, _, _, info = env.step(MetaAction.FASTER)
    assert info["v_ref"] == 30.0 and info["l_sw"] == 0
    lanes, truncated = [], False
    while not truncated:
        _, reward, terminated, truncated, info = env.step(MetaAction.IDLE)
        assert not terminated and 0.0 <= reward <= 1.0
        lanes.append(info["lane"])
    assert lanes[-1] == lane0 + 1 and info["speed"] > 27.0  # the NMPC drove the change, towards 30 m/s


def test_mpc_baseline_runs_through_the_env_and_sees_traffic():
    env = LaneChangeEnv(overrides=[*SHORT, "duration=3", "gym.flow=dense", "gym.warmup_s=40", "gym.baseline=true"])
    try:
        obs, _ = env.reset(seed=1)
        steps, rewards, truncated, seen = 0, [], False, []
        while not truncated:
            obs, reward, terminated, truncated, info = env.step(MetaAction.SLOWER)  # ignored: the MPC decides
            assert not terminated and info["v_ref"] == 27.0
            rewards.append(reward)
            seen.append(obs[1:, 0].sum())
            steps += 1
        assert steps == 30 and all(0.0 <= r <= 1.0 for r in rewards)
        assert max(seen) >= 1  # perceived vehicles in the observation
        assert np.all(np.abs(obs) <= 1.0)
    finally:
        env.close()


def test_benchmark_smoke_prints_one_json_object(capsys):
    import sys

    sys.path.insert(0, str(ROOT / "tests" / "bench"))
    import bench_gym

    out = bench_gym.main(["--smoke"])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["gym_steps"] == 12 and last["gym_steps_per_s"] > 0 and last["smoke"] is True
    assert last["gym_controller_ms_median"] > 0 and last["gym_rest_ms_median"] >= 0
    if out["highway_env_steps_per_s"] is not None:  # highway-env installed: measured beside it
        assert last["ratio"] == pytest.approx(out["gym_steps_per_s"] / out["highway_env_steps_per_s"], rel=1e-3)
