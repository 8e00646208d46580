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
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from hydra.utils import instantiate
from omegaconf import DictConfig
from tqdm import tqdm

from controller.experiment.config import (
    ego_params,
    episode_name,
    evaluation_road,
    is_replay,
    paired_params,
    parallel_jobs,
)
from controller.experiment.dataset import perceived_path
from controller.experiment.replay import take_over_record
from controller.experiment.report import aggregate
from controller.experiment.run import episode_files, finished, job_run, read_episode, still_current
from controller.experiment.setup import episode_setup
from controller.loop.clips import ClipRecorder, clips_npz, clips_path
from controller.loop.episode import failed_episode, run_episode
from controller.loop.fallbacks import FallbackWatch
from controller.loop.gui import SumoGui
from controller.loop.hooks import EpisodeHook
from controller.loop.recording import PerceivedTracks
from controller.loop.scenarios import NO_SCENARIO
from controller.replay.attribution import CollisionAttribution
from datagen.files import atomic_write_bytes, atomic_write_text
from datagen.workers import watch_parent

log = logging.getLogger(__name__)


def run_job(cfg: DictConfig) -> dict | None:
    """One (flow, seed): every policy on identical traffic. Failures are recorded, never raised.
    Returns the episode record (None: the folder belongs to another launch, nothing was written)."""
    out_dir = Path(cfg.out_dir)
    flow, seed = str(cfg.episode.flow), int(cfg.episode.seed)
    scenario = str(cfg.episode.get("scenario", NO_SCENARIO))
    name = episode_name(flow, seed, scenario)
    run = job_run(out_dir)
    if run is None:
        log.error("%s: %s belongs to another run now; this job writes nothing", name, out_dir)
        return None
    if run.pid != os.getpid() and run.host == socket.gethostname() and os.getppid() == run.pid:
        watch_parent(run.pid)  # a local worker (joblib, submitit_local) ends with the leader
    record_path, _ = episode_files(out_dir, name)
    if bool(cfg.get("resume", False)):
        done = read_episode(record_path)
        if done is not None and run.owns(done) and finished(done):
            log.info("%s: finished earlier in this run, skipped (resume=true)", name)
            if cfg.progress:
                print(f"{name}: finished earlier in this run, skipped", flush=True)
            return done
    record = {
        "flow": flow,
        "seed": seed,
        "duration_s": float(cfg.duration),
        **({"scenario": scenario} if scenario != NO_SCENARIO else {}),
        **(take_over_record(cfg, flow) if is_replay(cfg) else {}),
        "run_id": run.run_id,
        "config_digest": run.config_digest,
        "attempt": run.attempt,
        "policies": {},
    }
    results = run_policies(cfg, name, flow, seed, scenario, run.checkpoints)
    record["policies"] = {policy: r.summary for policy, r in results.items()}
    if not still_current(out_dir, run):
        log.error("%s: %s belongs to another run now; this job writes nothing", name, out_dir)
        return None
    if not write_episode(out_dir, name, record, results):
        return None
    if cfg.progress:
        report_progress(out_dir, run, name, record)
    try:
        aggregate(out_dir, list(cfg.policies), plots=False, quiet=True, run=run, paired=paired_params(cfg))
    except Exception as exc:  # noqa: BLE001 - the final callback aggregates again
        log.warning("interim aggregation failed: %s", exc)
    return record


@dataclass
class PolicyResult:
    """One policy's episode: its summary (or the failure's record) and, when it ran to the end, its
    trace and lane-change clips."""

    summary: dict
    trace: pd.DataFrame | None = None
    clips: dict | None = None


class ProgressBar(EpisodeHook):
    """A per-step progress bar in seconds of ego driving (off when episodes run in parallel)."""

    def __init__(self, bar: tqdm, steps_per_unit: int) -> None:
        self.bar, self.steps_per_unit, self.steps = bar, steps_per_unit, 0

    def stepped(self, env, view) -> None:
        self.steps += 1
        if self.steps % self.steps_per_unit == 0:
            self.bar.update(1)


def run_policies(
    cfg: DictConfig, name: str, flow: str, seed: int, scenario: str, pins: dict | None = None
) -> dict[str, PolicyResult]:
    """Every policy of ``cfg.policies`` on the episode's identical traffic, one after the other (in one
    sumo-gui window with ``gui=true``); a policy that fails is recorded with its reason, the others go on.
    ``pins``: the checkpoints' digests the run recorded (each job loads those bytes or fails)."""
    out_dir = Path(cfg.out_dir)
    gui = SumoGui(instantiate(cfg.gui_view), evaluation_road(cfg), ego_params(cfg)) if cfg.gui else None
    # Per-step bars only when episodes run one at a time; in parallel each finished episode prints a line.
    bars = bool(cfg.progress) and parallel_jobs() == 1
    results = {}
    for policy in cfg.policies:
        setup = episode_setup(cfg, policy, flow, seed, scenario, pins=pins)
        steps_per_s = int(round(1.0 / setup.sumo.step_length))
        bar = tqdm(
            total=int(round(setup.spec.duration)),
            desc=f"{name} {policy:>11}",
            unit="s",
            disable=not bars,
            leave=False,
        )
        clips = ClipRecorder(instantiate(cfg.clips), setup.sumo.step_length, int(cfg.decision.T))
        fallbacks = FallbackWatch(instantiate(cfg.prediction_fallbacks))
        tracks = PerceivedTracks() if cfg.dataset_out else None  # dataset_out: what perception saw
        # a replay's collisions by whose they were (controller/replay/attribution.py)
        whose = (
            CollisionAttribution(
                setup.ego.length, setup.ego.width, float(cfg.traffic.lane_window_s), setup.sumo.step_length
            )
            if is_replay(cfg)
            else None
        )
        extra = [h for h in (tracks, whose) if h is not None]
        hooks = (clips, fallbacks, ProgressBar(bar, steps_per_s), *extra)
        try:
            summary, trace = run_episode(setup, hooks, gui)
            if whose is not None:
                summary |= whose.summary()
            fallbacks.check()  # too many predictions fell back: the episode fails with the reason
            if tracks is not None:  # the dataset is written at the end of the run
                tracks.save(perceived_path(out_dir, flow, seed, policy, scenario))
            trace.insert(0, "policy", policy)
            results[policy] = PolicyResult(summary, trace, clips.arrays())
            log.info(
                "%s %s: %.2f m/s, %d lane changes, %d collisions",
                name,
                policy,
                summary["mean_speed_mps"],
                summary["lane_changes"],
                summary["collisions"],
            )
        except Exception as exc:  # an episode that fails is recorded with its reason; the others go on
            results[policy] = PolicyResult(failed_episode(exc))
            log.error("%s %s failed: %s", name, policy, exc)
        finally:
            bar.close()
    if gui is not None:
        gui.close()
    return results


def write_episode(out_dir: Path, name: str, record: dict, results: dict[str, PolicyResult]) -> bool:
    """The episode's trace (every policy's rows), clips and record, each written atomically; False
    (logged) when the disk refused, the files there staying whole."""
    record_path, trace_path = episode_files(out_dir, name)
    traces = [r.trace for r in results.values() if r.trace is not None]
    clips = {policy: r.clips for policy, r in results.items() if r.clips is not None}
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
        return False
    return True


def report_progress(out_dir: Path, run, name: str, record: dict) -> None:
    """One line per finished episode: how many of the run's are done, and each policy's mean speed."""
    done = sum(1 for n in run.episodes if (r := read_episode(episode_files(out_dir, n)[0])) and run.owns(r))
    speeds = ", ".join(
        f"{p} {r['mean_speed_mps']:.2f} m/s" if not r.get("failed") else f"{p} FAILED"
        for p, r in record["policies"].items()
    )
    print(f"[{done}/{len(run.episodes)} episodes] {name}: {speeds}", flush=True)


def _json(o):
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o))
