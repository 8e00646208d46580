"""Benchmark: steps per second of the Gym environment (controller/gym_env.py) beside HighwayEnv's
highway-v0 at its defaults, side by side in one run.

    python tests/bench/bench_gym.py [--steps 300] [--highway-steps 100] [--smoke]

Both are stepped with seeded random meta-actions (``Discrete(5)``), resetting at the end of an episode;
only the ``step`` calls are timed (resets apart, ``*_reset_s``). The Gym environment also runs the
paper's MPC decision through it (``gym.baseline=true``). A step is 0.1 s of traffic here (SUMO, the
perception, the predictor, the decision's LPs and the NMPC, the plant) and 1 s in highway-v0 (its
``policy_frequency`` 1 Hz, 15 simulation steps): ``*_sim_s_per_s`` compares simulated time per wall
second. Where the time goes: ``gym_controller_ms_median`` (perceive, predict, decide and control: the
timed step of the evaluation), of it ``gym_nmpc_ms_median`` (the NMPC solve), and
``gym_rest_ms_median`` (SUMO's step, placing the ego, the observation and reward). ``--smoke``: a few
steps of each on an empty road, in seconds, without the baseline (for the tests); without highway-env
its half is skipped (``highway_env_steps_per_s`` null). One JSON object last.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
SMOKE = [
    "gym.flow=light",
    "gym.warmup_s=5",
    "gym.duration_s=1",
    "control.codegen=false",
    "gym.target_speeds_mps=[${decision.v_ref}]",
]
"""The smoke run: 1 s episodes on a nearly empty road, the NMPC uncompiled and at one speed."""


def run_gym(overrides: list[str], steps: int, seed: int) -> dict:
    """``steps`` random meta-actions in :class:`controller.gym_env.LaneChangeEnv`: steps per second and
    the per-step split."""
    from controller.gym_env import LaneChangeEnv

    os.chdir(ROOT)  # the config's paths are relative to the repo root
    env = LaneChangeEnv(overrides=overrides)
    env.action_space.seed(seed)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    reset_s = [time.perf_counter() - t0]
    step_s, ctrl_ms, nmpc_ms = [], [], []
    try:
        while len(step_s) < steps:
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            step_s.append(time.perf_counter() - t0)
            ctrl_ms.append(env.trace.rows[-1]["step_ms"])
            res = env.episode.driver.last_control
            nmpc_ms.append(res.solve_ms if res is not None else 0.0)
            if terminated or truncated:
                t0 = time.perf_counter()
                env.reset()
                reset_s.append(time.perf_counter() - t0)
    finally:
        env.close()
    rest = [1e3 * s - c for s, c in zip(step_s, ctrl_ms, strict=True)]
    return {
        "steps_per_s": len(step_s) / sum(step_s),
        "step_ms_median": 1e3 * statistics.median(step_s),
        "controller_ms_median": statistics.median(ctrl_ms),
        "nmpc_ms_median": statistics.median(nmpc_ms),
        "rest_ms_median": statistics.median(rest),
        "reset_s": statistics.median(reset_s),
        "steps": len(step_s),
    }


def run_highway(steps: int, seed: int, smoke: bool) -> dict | None:
    """``steps`` random meta-actions in highway-v0 at its defaults (``smoke``: 10 vehicles); None
    without highway-env."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401 - registers highway-v0
    except ImportError:
        print("highway-env is not installed (pip install highway-env): its half is skipped", file=sys.stderr)
        return None
    env = gym.make("highway-v0", config={"vehicles_count": 10} if smoke else None)
    env.action_space.seed(seed)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    reset_s = [time.perf_counter() - t0]
    step_s = []
    while len(step_s) < steps:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        step_s.append(time.perf_counter() - t0)
        if terminated or truncated:
            t0 = time.perf_counter()
            env.reset()
            reset_s.append(time.perf_counter() - t0)
    env.close()
    return {
        "steps_per_s": len(step_s) / sum(step_s),
        "step_ms_median": 1e3 * statistics.median(step_s),
        "reset_s": statistics.median(reset_s),
        "steps": len(step_s),
        "step_s_simulated": 1.0 / env.unwrapped.config["policy_frequency"],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="Gym environment steps (0.1 s each)")
    ap.add_argument("--highway-steps", type=int, default=100, help="highway-v0 steps (1 s each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="a few steps of each, in seconds")
    args = ap.parse_args(argv)
    steps, hw_steps = (12, 2) if args.smoke else (args.steps, args.highway_steps)
    ours = run_gym(SMOKE if args.smoke else [], steps, args.seed)
    baseline = None if args.smoke else run_gym(["gym.baseline=true"], steps, args.seed)
    hw = run_highway(hw_steps, args.seed, args.smoke)
    out = {
        "smoke": args.smoke,
        "cpus": os.cpu_count(),
        "gym_steps_per_s": ours["steps_per_s"],
        "gym_baseline_steps_per_s": baseline["steps_per_s"] if baseline else None,
        "highway_env_steps_per_s": hw["steps_per_s"] if hw else None,
        "ratio": ours["steps_per_s"] / hw["steps_per_s"] if hw else None,
        "gym_sim_s_per_s": 0.1 * ours["steps_per_s"],
        "highway_env_sim_s_per_s": hw["step_s_simulated"] * hw["steps_per_s"] if hw else None,
        **{f"gym_{k}": v for k, v in ours.items() if k != "steps_per_s"},
        **({f"gym_baseline_{k}": v for k, v in baseline.items() if k != "steps_per_s"} if baseline else {}),
        **({f"highway_env_{k}": v for k, v in hw.items() if k != "steps_per_s"} if hw else {}),
    }
    if hw:
        out["sim_ratio"] = out["gym_sim_s_per_s"] / out["highway_env_sim_s_per_s"]
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()}))
    return out


if __name__ == "__main__":
    main()
