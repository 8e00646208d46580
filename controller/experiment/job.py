"""The evaluation's Hydra job: one (scenario, flow, seed) episode with every policy on the same traffic.

Hydra runs :func:`run_job` once per (scenario, flow, seed) of the multirun (``controller/evaluate.py``;
the scenario ``none`` unless one is chosen, :mod:`controller.loop.scenarios`). It writes
``out_dir/episodes/<flow>_s<seed>.json`` (``<scenario>_<flow>_s<seed>`` with a scenario; with the run's
id and config digest, and the SHA-256 of the trace) and ``out_dir/traces/<flow>_s<seed>.csv``
(atomically), and then re-aggregates the run's finished episodes into ``out_dir/results.json``, so an
interrupted run keeps what it finished
(:mod:`controller.experiment.callback` aggregates, prints and plots once more at the end). It works only
for the run that owns ``out_dir`` (:mod:`controller.experiment.run`): a job whose launch no longer owns
the folder writes nothing, a job whose parent is the leader ends with it
(:func:`datagen.workers.watch_parent`), and with ``resume=true`` an episode the run finished is skipped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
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
    make_scenario,
    paired_params,
    parallel_jobs,
    warmup_time,
)
from controller.experiment.dataset import perceived_path
from controller.experiment.report import aggregate
from controller.experiment.run import episode_files, finished, job_run, read_episode, still_current
from controller.loop.clips import ClipRecorder, clips_npz, clips_path
from controller.loop.episode import SUMO_POLICY, EpisodeSpec, LoopParams, failed_episode, run_episode
from controller.loop.fallbacks import FallbackWatch
from controller.loop.gui import SumoGui
from controller.loop.recording import PerceivedTracks
from controller.loop.scenarios import NO_SCENARIO
from datagen.files import atomic_write_bytes, atomic_write_text
from datagen.perturbations import Perturbations
from datagen.scenario import Flow
from datagen.workers import watch_parent

log = logging.getLogger(__name__)


def run_job(cfg: DictConfig) -> dict | None:
    """One (flow, seed): every policy on identical traffic. Failures are recorded, never raised.
    Returns the episode record (None: the folder belongs to another launch, nothing was written)."""
    out_dir = Path(cfg.out_dir)
    flow_name, seed = str(cfg.episode.flow), int(cfg.episode.seed)
    scenario_name = str(cfg.episode.get("scenario", NO_SCENARIO))
    name = episode_name(flow_name, seed, scenario_name)
    run = job_run(out_dir)
    if run is None:
        log.error("%s: %s belongs to another run now; this job writes nothing", name, out_dir)
        return None
    if run.pid != os.getpid() and run.host == socket.gethostname() and os.getppid() == run.pid:
        watch_parent(run.pid)  # a local worker (joblib, submitit_local) ends with the leader
    record_path, trace_path = episode_files(out_dir, name)
    if bool(cfg.get("resume", False)):
        done = read_episode(record_path)
        if done is not None and run.owns(done) and finished(done):
            log.info("%s: finished earlier in this run, skipped (resume=true)", name)
            if cfg.progress:
                print(f"{name}: finished earlier in this run, skipped", flush=True)
            return done
    road = evaluation_road(cfg)
    flow = Flow.from_config(flow_name, cfg.flow_defs[flow_name])
    opts = instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args))
    perturb = Perturbations.from_config(cfg.perturbations)
    ego = ego_params(cfg)
    loop: LoopParams = instantiate(cfg.loop)
    scenario = make_scenario(cfg, scenario_name)  # None: no scripted event
    reaction = instantiate(cfg.reaction) if scenario is not None else None
    spec_kw = dict(
        scenario=scenario,
        flow=flow,
        seed=seed,
        duration=float(cfg.duration),
        warmup_time=warmup_time(cfg, road),
        traffic_tail_s=float(cfg.evaluation.traffic_tail_s),
    )
    record = {
        "flow": flow_name,
        "seed": seed,
        "duration_s": float(cfg.duration),
        **({"scenario": scenario_name} if scenario is not None else {}),
        "run_id": run.run_id,
        "config_digest": run.config_digest,
        "attempt": run.attempt,
        "policies": {},
    }
    traces = []
    clips = {}  # policy -> the scenes around its lane changes (the animation's)
    clip_params = instantiate(cfg.clips)
    gui = SumoGui(instantiate(cfg.gui_view), road, ego) if cfg.gui else None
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

        recorder = ClipRecorder(clip_params, opts.step_length, int(cfg.decision.T))
        fallbacks = FallbackWatch(instantiate(cfg.prediction_fallbacks))
        tracks = PerceivedTracks() if cfg.dataset_out else None  # dataset_out: what perception saw
        try:
            summary, trace = run_episode(
                EpisodeSpec(policy=policy, **spec_kw),
                road,
                opts,
                perturb,
                ego,
                loop,
                instantiate(cfg.perception),
                make_driver=(
                    None if policy == SUMO_POLICY else make_driver_factory(cfg, policy, road, run.checkpoints)
                ),
                gui=gui,
                progress=tick,
                hooks=(recorder, fallbacks),
                tracks=tracks,
                reaction=reaction,
            )
            fallbacks.check()  # too many predictions fell back: the episode fails with the reason
            clips[policy] = recorder.arrays()
            if tracks is not None:  # the dataset is written at the end of the run
                tracks.save(perceived_path(out_dir, flow_name, seed, policy, scenario_name))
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
    if gui is not None:
        gui.close()
    if not still_current(out_dir, run):
        log.error("%s: %s belongs to another run now; this job writes nothing", name, out_dir)
        return None
    try:
        if traces:
            data = pd.concat(traces, ignore_index=True).to_csv(index=False, float_format="%.6g").encode()
            record["trace_sha256"] = hashlib.sha256(data).hexdigest()
            atomic_write_bytes(trace_path, data)
        else:  # no policy ran to the end: no trace, and none from an earlier attempt at this episode
            record["trace_sha256"] = None
            trace_path.unlink(missing_ok=True)
        if clips:
            atomic_write_bytes(clips_path(out_dir, name), clips_npz(clips))
        else:
            clips_path(out_dir, name).unlink(missing_ok=True)
        atomic_write_text(record_path, json.dumps(record, indent=2, default=_json) + "\n")
    except OSError as exc:  # the disk full: this episode is not recorded, the files there stay whole
        log.error(
            "%s: writing into %s failed (%s): the episode is not recorded", name, out_dir, exc.strerror or exc
        )
        return None
    if cfg.progress:
        done = sum(
            1 for n in run.episodes if (r := read_episode(episode_files(out_dir, n)[0])) and run.owns(r)
        )
        total = len(run.episodes)
        speeds = ", ".join(
            f"{p} {r['mean_speed_mps']:.2f} m/s" if not r.get("failed") else f"{p} FAILED"
            for p, r in record["policies"].items()
        )
        print(f"[{done}/{total} episodes] {name}: {speeds}", flush=True)
    try:
        aggregate(out_dir, list(cfg.policies), plots=False, quiet=True, run=run, paired=paired_params(cfg))
    except Exception as exc:  # noqa: BLE001 - the final callback aggregates again
        log.warning("interim aggregation failed: %s", exc)
    return record


def _json(o):
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o))
