"""The evaluation job behind ``controller/evaluate.py``: checks, episodes, results (issue #5).

Hydra runs it as a multirun: one job per (flow, seed) drives every policy on that traffic and writes
``out_dir/episodes/<flow>_s<seed>.json`` and ``out_dir/traces/<flow>_s<seed>.csv`` (atomically); the
:class:`ReportCallback` checks the whole config before any SUMO starts and, at the end, aggregates
every finished episode into ``out_dir/results.json``, prints the comparison table and draws the plots.
Each job also re-aggregates after its episode, so an interrupted run keeps what it finished.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
from dataclasses import replace
from pathlib import Path

from hydra.experimental.callback import Callback
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.loop.sumo_env import EgoParams
from controller.loop.episode import SUMO_POLICY, EpisodeSpec, LoopParams, MPCDriver, failed_episode, run_episode
from datagen.files import atomic_write_bytes, atomic_write_text
from datagen.pipeline import perturbations as parse_perturbations
from datagen.road import Road
from datagen.traffic import Flow

log = logging.getLogger(__name__)

if not OmegaConf.has_resolver("csv"):
    OmegaConf.register_new_resolver("csv", lambda xs: ",".join(str(x) for x in xs))
if not OmegaConf.has_resolver("neg"):
    OmegaConf.register_new_resolver("neg", lambda x: -float(x))
if not OmegaConf.has_resolver("ratio"):
    OmegaConf.register_new_resolver("ratio", lambda a, b: float(a) / float(b))


class EvaluationError(ValueError):
    """Bad evaluation input, reported as one line before any SUMO starts."""


def mpc_policies(cfg: DictConfig) -> list[str]:
    return [p for p in cfg.policies if p != SUMO_POLICY]


def validate(cfg: DictConfig) -> None:
    """Every check that can fail before SUMO starts: flows, policies, numbers, the checkpoint."""
    known_flows = sorted(cfg.flow_defs)
    if not cfg.flows:
        raise EvaluationError(f"flows is empty: choose from {known_flows}")
    for f in cfg.flows:
        if f not in cfg.flow_defs:
            raise EvaluationError(f"unknown flow '{f}': choose from {known_flows} (conf/flow/*.yaml)")
    known_policies = [SUMO_POLICY, *sorted(cfg.predictors)]
    if not cfg.policies:
        raise EvaluationError(f"policies is empty: choose from {known_policies}")
    for p in cfg.policies:
        if p not in known_policies:
            raise EvaluationError(f"unknown policy '{p}': choose from {known_policies}")
    if not cfg.seeds:
        raise EvaluationError("seeds is empty: e.g. seeds=[1001]")
    if not float(cfg.duration) > 0:
        raise EvaluationError(f"duration must be positive, got {cfg.duration}")
    check_consistency(cfg)
    if cfg.gui and not os.environ.get("DISPLAY"):
        raise EvaluationError("gui=true needs a display (DISPLAY is not set): run without gui=true")
    for p in mpc_policies(cfg):
        make_predictor(cfg, p)  # loads and checks the checkpoint for cslstm


def check_consistency(cfg: DictConfig) -> None:
    """The values several config groups must agree on (one line naming both keys where they do not)."""
    dt = float(cfg.sumo.step_length)
    pairs = [
        ("decision.T_s", float(cfg.decision.T_s), "sumo.step_length", dt),
        ("control.T_s", float(cfg.control.T_s), "sumo.step_length", dt),
        ("control.T", int(cfg.control.T), "decision.T", int(cfg.decision.T)),
        ("ego.length", float(cfg.ego.length), "decision.b", float(cfg.decision.b)),
        ("loop.min_gap", float(cfg.loop.min_gap), "decision.ds_min", float(cfg.decision.ds_min)),
    ]
    for name, pred in cfg.predictors.items():
        pairs.append((f"predictors.{name}.frame_rate_hz", float(pred.frame_rate_hz), "1 / sumo.step_length", 1.0 / dt))
        if pred.get("history") is not None:
            pairs.append((f"predictors.{name}.history", int(pred.history), "perception.history_frames", int(cfg.perception.history_frames)))
        if int(pred.horizon) < int(cfg.decision.T):
            raise EvaluationError(f"predictors.{name}.horizon={pred.horizon} is shorter than decision.T={cfg.decision.T}")
    for a, va, b, vb in pairs:
        if abs(va - vb) > 1e-9 * max(1.0, abs(vb)):
            raise EvaluationError(f"{a}={va:g} must equal {b}={vb:g}")
    if float(cfg.loop.context_range) < float(cfg.perception.track_range):
        raise EvaluationError(f"loop.context_range={cfg.loop.context_range} must cover perception.track_range={cfg.perception.track_range}")


def make_predictor(cfg: DictConfig, policy: str):
    try:
        return instantiate(cfg.predictors[policy])
    except Exception as exc:  # the predictors raise one-line ValueErrors; Hydra wraps them
        cause = exc
        while getattr(cause, "__cause__", None) is not None:
            cause = cause.__cause__
        raise EvaluationError(str(cause).splitlines()[0] if str(cause) else repr(cause)) from None


def evaluation_road(cfg: DictConfig) -> Road:
    """The recorder's road, long enough for the ego's whole episode."""
    base: Road = instantiate(cfg.road)
    need = cfg.ego.depart_x + cfg.control.v_max * float(cfg.duration) + cfg.evaluation.road_margin_m
    return replace(base, length=max(base.length, need))


def warmup_time(cfg: DictConfig, road: Road) -> float:
    """Traffic time before the ego enters: long enough that traffic is ahead of the ego all episode."""
    ahead = cfg.ego.depart_x + (cfg.control.v_max - road.speed_limit) * float(cfg.duration) + cfg.evaluation.traffic_ahead_m
    return ahead / road.speed_limit + cfg.evaluation.warmup_margin_s


def make_driver_factory(cfg: DictConfig, policy: str, road: Road):
    from controller.mpc.control import LaneChangeController
    from controller.mpc.decision import LaneChangeDecision

    def make():
        vehicle = instantiate(cfg.vehicle)
        predictor = make_predictor(cfg, policy)
        baseline = predictor if policy == "frozen_time" else instantiate(cfg.predictors.frozen_time)
        return MPCDriver(
            predictor=predictor,
            decision=LaneChangeDecision(instantiate(cfg.decision), road),
            controller=LaneChangeController(instantiate(cfg.control), vehicle, road),
            vehicle=vehicle, road=road, ego=ego_params(cfg, sumo_drives=False), loop=instantiate(cfg.loop),
            baseline=baseline,  # frozen time, scored beside the policy's predictor on the same scenes
        )

    return make


def ego_params(cfg: DictConfig, sumo_drives: bool = True) -> EgoParams:
    d = OmegaConf.to_container(cfg.ego, resolve=True)
    d.pop("_target_", None)
    attrs = d.pop("sumo_attributes", {}) or {}
    return EgoParams(**d, sumo_attributes=tuple(attrs.items()) if sumo_drives else ())


def episode_name(flow: str, seed: int) -> str:
    return f"{flow}_s{seed}"


def run_job(cfg: DictConfig) -> dict:
    """One (flow, seed): every policy on identical traffic. Failures are recorded, never raised."""
    import pandas as pd
    from tqdm import tqdm

    out_dir = Path(cfg.out_dir)
    flow_name, seed = str(cfg.episode.flow), int(cfg.episode.seed)
    name = episode_name(flow_name, seed)
    road = evaluation_road(cfg)
    flow = Flow.from_config(flow_name, cfg.flow_defs[flow_name])
    opts = instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args))
    perturb = parse_perturbations(cfg.perturbations)
    ego = ego_params(cfg)
    loop: LoopParams = instantiate(cfg.loop)
    spec_kw = dict(flow=flow, seed=seed, duration=float(cfg.duration), warmup_time=warmup_time(cfg, road),
                   traffic_tail_s=float(cfg.evaluation.traffic_tail_s))
    record = {"flow": flow_name, "seed": seed, "duration_s": float(cfg.duration), "policies": {}}
    traces = []
    # Per-step bars only when episodes run one at a time; in parallel each finished episode prints a line.
    bars = bool(cfg.progress) and _parallel_jobs() == 1
    for policy in cfg.policies:
        bar = tqdm(total=int(round(float(cfg.duration))), desc=f"{name} {policy:>11}", unit="s",
                   disable=not bars, leave=False)
        steps = [0]

        def tick():
            steps[0] += 1
            if steps[0] % 10 == 0:
                bar.update(1)

        try:
            summary, trace = run_episode(
                EpisodeSpec(policy=policy, **spec_kw), road, opts, perturb, ego, loop, instantiate(cfg.perception),
                make_driver=None if policy == SUMO_POLICY else make_driver_factory(cfg, policy, road),
                gui=bool(cfg.gui), progress=tick,
            )
            trace.insert(0, "policy", policy)
            traces.append(trace)
            record["policies"][policy] = summary
            log.info("%s %s: %.2f m/s, %d lane changes, %d collisions", name, policy,
                     summary["mean_speed_mps"], summary["lane_changes"], summary["collisions"])
        except Exception as exc:  # an episode that fails is recorded with its reason; the others go on
            record["policies"][policy] = failed_episode(exc)
            log.error("%s %s failed: %s", name, policy, exc)
        finally:
            bar.close()
    if traces:
        data = pd.concat(traces, ignore_index=True).to_csv(index=False, float_format="%.6g").encode()
        atomic_write_bytes(out_dir / "traces" / f"{name}.csv", data)
    atomic_write_text(out_dir / "episodes" / f"{name}.json", json.dumps(record, indent=2, default=_json) + "\n")
    if cfg.progress:
        done = len(list((out_dir / "episodes").glob("*.json")))
        total = len(cfg.flows) * len(cfg.seeds)
        speeds = ", ".join(
            f"{p} {r['mean_speed_mps']:.2f} m/s" if not r.get("failed") else f"{p} FAILED"
            for p, r in record["policies"].items()
        )
        print(f"[{done}/{total} episodes] {name}: {speeds}", flush=True)
    try:
        from controller.experiment.report import aggregate

        aggregate(out_dir, list(cfg.policies), plots=False, quiet=True)
    except Exception as exc:  # noqa: BLE001 - the final callback aggregates again
        log.warning("interim aggregation failed: %s", exc)
    return record


def _parallel_jobs() -> int:
    try:
        from hydra.core.hydra_config import HydraConfig

        return int(HydraConfig.get().launcher.get("n_jobs", 1) or 1)
    except Exception:  # noqa: BLE001 - not under Hydra
        return 1


def _json(o):
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o))


class ReportCallback(Callback):
    """Checks before the multirun starts; aggregates, prints and plots when it ends."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            validate(config)
        except EvaluationError as exc:
            sys.exit(f"error: {exc}")
        out = Path(config.out_dir)
        for sub in ("episodes", "traces"):  # a fresh comparison: earlier episodes of this out_dir go
            d = out / sub
            if d.exists():
                for p in d.iterdir():
                    p.unlink()

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from controller.experiment.report import aggregate

        aggregate(Path(config.out_dir), list(config.policies), plots=True, quiet=False,
                  figures_dir=config.get("figures_dir"), road=evaluation_road(config),
                  ego_size=(float(config.ego.length), float(config.ego.width)))
