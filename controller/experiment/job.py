"""The evaluation's Hydra job: one (flow, seed) episode with every policy on the same traffic.

Hydra runs :func:`run_job` once per (flow, seed) of the multirun (``controller/evaluate.py``). It writes
``out_dir/episodes/<flow>_s<seed>.json`` and ``out_dir/traces/<flow>_s<seed>.csv`` (atomically) and then
re-aggregates every finished episode into ``out_dir/results.json``, so an interrupted run keeps what it
finished (:mod:`controller.experiment.callback` aggregates, prints and plots once more at the end).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pandas as pd
from hydra.utils import instantiate
from omegaconf import DictConfig
from tqdm import tqdm

from controller.experiment.config import (
    ego_params,
    episode_name,
    evaluation_road,
    make_driver_factory,
    parallel_jobs,
    warmup_time,
)
from controller.experiment.dataset import perceived_path
from controller.experiment.report import aggregate
from controller.loop.episode import SUMO_POLICY, EpisodeSpec, LoopParams, failed_episode, run_episode
from controller.loop.recording import PerceivedTracks
from datagen.files import atomic_write_bytes, atomic_write_text
from datagen.perturbations import Perturbations
from datagen.scenario import Flow

log = logging.getLogger(__name__)


def run_job(cfg: DictConfig) -> dict:
    """One (flow, seed): every policy on identical traffic. Failures are recorded, never raised."""
    out_dir = Path(cfg.out_dir)
    flow_name, seed = str(cfg.episode.flow), int(cfg.episode.seed)
    name = episode_name(flow_name, seed)
    road = evaluation_road(cfg)
    flow = Flow.from_config(flow_name, cfg.flow_defs[flow_name])
    opts = instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args))
    perturb = Perturbations.from_config(cfg.perturbations)
    ego = ego_params(cfg)
    loop: LoopParams = instantiate(cfg.loop)
    spec_kw = dict(
        flow=flow,
        seed=seed,
        duration=float(cfg.duration),
        warmup_time=warmup_time(cfg, road),
        traffic_tail_s=float(cfg.evaluation.traffic_tail_s),
    )
    record = {"flow": flow_name, "seed": seed, "duration_s": float(cfg.duration), "policies": {}}
    traces = []
    # Per-step bars only when episodes run one at a time; in parallel each finished episode prints a line.
    bars = bool(cfg.progress) and parallel_jobs() == 1
    for policy in cfg.policies:
        bar = tqdm(
            total=int(round(float(cfg.duration))),
            desc=f"{name} {policy:>11}",
            unit="s",
            disable=not bars,
            leave=False,
        )
        steps = [0]

        def tick(bar=bar, steps=steps):
            steps[0] += 1
            if steps[0] % 10 == 0:
                bar.update(1)

        recorder = PerceivedTracks() if cfg.dataset_out else None
        try:
            summary, trace = run_episode(
                EpisodeSpec(policy=policy, **spec_kw),
                road,
                opts,
                perturb,
                ego,
                loop,
                instantiate(cfg.perception),
                make_driver=None if policy == SUMO_POLICY else make_driver_factory(cfg, policy, road),
                gui=bool(cfg.gui),
                progress=tick,
                recorder=recorder,
            )
            if recorder is not None:  # dataset_out: the dataset is written at the end of the run
                recorder.save(perceived_path(out_dir, flow_name, seed, policy))
            trace.insert(0, "policy", policy)
            traces.append(trace)
            record["policies"][policy] = summary
            log.info(
                "%s %s: %.2f m/s, %d lane changes, %d collisions",
                name,
                policy,
                summary["mean_speed_mps"],
                summary["lane_changes"],
                summary["collisions"],
            )
        except Exception as exc:  # an episode that fails is recorded with its reason; the others go on
            record["policies"][policy] = failed_episode(exc)
            log.error("%s %s failed: %s", name, policy, exc)
        finally:
            bar.close()
    if traces:
        data = pd.concat(traces, ignore_index=True).to_csv(index=False, float_format="%.6g").encode()
        atomic_write_bytes(out_dir / "traces" / f"{name}.csv", data)
    atomic_write_text(
        out_dir / "episodes" / f"{name}.json", json.dumps(record, indent=2, default=_json) + "\n"
    )
    if cfg.progress:
        done = len(list((out_dir / "episodes").glob("*.json")))
        total = len(cfg.flows) * len(cfg.seeds)
        speeds = ", ".join(
            f"{p} {r['mean_speed_mps']:.2f} m/s" if not r.get("failed") else f"{p} FAILED"
            for p, r in record["policies"].items()
        )
        print(f"[{done}/{total} episodes] {name}: {speeds}", flush=True)
    try:
        aggregate(out_dir, list(cfg.policies), plots=False, quiet=True)
    except Exception as exc:  # noqa: BLE001 - the final callback aggregates again
        log.warning("interim aggregation failed: %s", exc)
    return record


def _json(o):
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o))
