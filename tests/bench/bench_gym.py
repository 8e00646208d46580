"""Benchmark: steps per second of the Gym environment (controller/gym_env.py) beside HighwayEnv's
highway-v0 at its defaults (and highway-fast-v0, its faster variant), side by side in one run.

    python tests/bench/bench_gym.py [--rounds 30] [--smoke]

Every env is stepped with seeded random meta-actions (``Discrete(5)``), reset at the end of an episode;
only the ``step`` calls are timed (resets apart, ``*_reset_s``: the first reset of the Gym env builds
its NMPCs, one per target speed, compiled to C once and cached). The envs are stepped in interleaved
rounds (``gym_steps_per_round`` Gym steps, then one step of each highway env), so that a machine whose
load changes during the run slows them alike. A step is 0.1 s of traffic here (SUMO, the perception,
the predictor, the decision's LPs and the NMPC, the plant) and 1 s in highway-v0 (``policy_frequency``
1 Hz, 15 simulation steps of 50 vehicles): ``*_sim_s_per_s`` compares simulated time per wall second.
Where the time goes: ``gym_controller_ms_median`` (perceive, predict, decide and control: the evaluation's
timed step), of it ``gym_nmpc_ms_median`` (the NMPC solve), and ``gym_rest_ms_median`` (SUMO's step,
placing the ego, the observation and reward). After the rounds, the paper's MPC decision through the env
(``gym.baseline=true``) is timed alone (libsumo runs one simulation per process). ``--smoke``: a few
steps of each on an empty road (highway envs with 10 vehicles), in seconds, for the tests; without
highway-env its half is skipped (``highway_env_steps_per_s`` null). One JSON object last.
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
    "duration=1",
    "control.codegen=false",
    "gym.target_speeds_mps=[${decision.v_ref}]",
]
"""The smoke run: 1 s episodes on a nearly empty road, the NMPC uncompiled and at one speed."""


class Stepper:
    """One env stepped with seeded random actions: the step times, and the resets'."""

    def __init__(self, env, seed: int, on_step=None) -> None:
        self.env, self.on_step = env, on_step
        env.action_space.seed(seed)
        t0 = time.perf_counter()
        env.reset(seed=seed)
        self.reset_s, self.step_s = [time.perf_counter() - t0], []

    def step(self) -> None:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = self.env.step(self.env.action_space.sample())
        self.step_s.append(time.perf_counter() - t0)
        if self.on_step is not None:
            self.on_step()
        if terminated or truncated:
            t0 = time.perf_counter()
            self.env.reset()
            self.reset_s.append(time.perf_counter() - t0)

    def figures(self) -> dict:
        return {
            "steps_per_s": len(self.step_s) / sum(self.step_s),
            "step_ms_median": 1e3 * statistics.median(self.step_s),
            "reset_s_first": self.reset_s[0],
            "reset_s_median": statistics.median(self.reset_s[1:]) if len(self.reset_s) > 1 else None,
            "steps": len(self.step_s),
        }


def gym_stepper(overrides: list[str], seed: int) -> tuple[Stepper, dict]:
    """:class:`controller.gym_env.LaneChangeEnv` with ``overrides``, and its per-step split (filled as it steps)."""
    from controller.gym_env import LaneChangeEnv

    os.chdir(ROOT)  # the config's paths are relative to the repo root
    env = LaneChangeEnv(overrides=overrides)
    split = {"controller_ms": [], "nmpc_ms": []}

    def record() -> None:
        split["controller_ms"].append(env.trace.rows[-1]["step_ms"])
        res = env.episode.driver.last_control
        split["nmpc_ms"].append(res.solve_ms if res is not None else 0.0)

    return Stepper(env, seed, record), split


def gym_figures(stepper: Stepper, split: dict) -> dict:
    rest = [1e3 * s - c for s, c in zip(stepper.step_s, split["controller_ms"], strict=True)]
    return stepper.figures() | {
        "controller_ms_median": statistics.median(split["controller_ms"]),
        "nmpc_ms_median": statistics.median(split["nmpc_ms"]),
        "rest_ms_median": statistics.median(rest),
    }


def highway_steppers(seed: int, smoke: bool) -> dict[str, Stepper]:
    """highway-v0 and highway-fast-v0 at their defaults (``smoke``: 10 vehicles); {} without highway-env."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401 - registers the highway envs
    except ImportError:
        print("highway-env is not installed (pip install highway-env): its half is skipped", file=sys.stderr)
        return {}
    config = {"vehicles_count": 10} if smoke else None
    return {
        name: Stepper(gym.make(env_id, config=config), seed)
        for name, env_id in (("highway_env", "highway-v0"), ("highway_env_fast", "highway-fast-v0"))
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30, help="interleaved rounds")
    ap.add_argument("--gym-steps-per-round", type=int, default=10, help="Gym env steps (0.1 s each) per round")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="a few steps of each, in seconds")
    args = ap.parse_args(argv)
    rounds, per_round = (2, 6) if args.smoke else (args.rounds, args.gym_steps_per_round)
    ours, split = gym_stepper(SMOKE if args.smoke else [], args.seed)
    highway = highway_steppers(args.seed, args.smoke)
    for _ in range(rounds):
        for _ in range(per_round):
            ours.step()
        for s in highway.values():
            s.step()
    ours.env.close()
    for s in highway.values():
        s.env.close()
    out = {"smoke": args.smoke, "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0]}
    fig = gym_figures(ours, split)
    hw = {name: s.figures() for name, s in highway.items()}
    sim_s = {name: s.env.unwrapped.config["policy_frequency"] ** -1.0 for name, s in highway.items()}
    out |= {
        "gym_steps_per_s": fig["steps_per_s"],
        "highway_env_steps_per_s": hw["highway_env"]["steps_per_s"] if hw else None,
        "ratio": fig["steps_per_s"] / hw["highway_env"]["steps_per_s"] if hw else None,
        "gym_sim_s_per_s": 0.1 * fig["steps_per_s"],
        **{f"{n}_sim_s_per_s": sim_s[n] * f["steps_per_s"] for n, f in hw.items()},
        **{f"gym_{k}": v for k, v in fig.items() if k != "steps_per_s"},
        **{f"{n}_{k}": v for n, f in hw.items() for k, v in f.items() if k != "steps_per_s"},
        **({"highway_env_fast_steps_per_s": hw["highway_env_fast"]["steps_per_s"]} if hw else {}),
    }
    if hw:
        out["sim_ratio"] = out["gym_sim_s_per_s"] / out["highway_env_sim_s_per_s"]
    if not args.smoke:  # the paper's MPC decision through the env, alone (one SUMO per process)
        base, base_split = gym_stepper(["gym.baseline=true"], args.seed)
        for _ in range(rounds * per_round):
            base.step()
        base.env.close()
        out |= {f"gym_baseline_{k}": v for k, v in gym_figures(base, base_split).items()}
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()}))
    return out


if __name__ == "__main__":
    main()
