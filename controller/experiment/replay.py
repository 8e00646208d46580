"""``traffic=replay`` in the evaluation (conf/traffic/replay.yaml, docs/replay.md): the recording's logs and
take-overs from ``source`` and ``raw_dir``, their checks, and one take-over's episode setup per policy.

The take-overs are the run's ``flows`` (the resolver ``replay_take_overs``, read once per process), with
one ``seed`` 0, so that a run sweeps, records, resumes and pairs them as it does flows and seeds.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.experiment.config import (
    EvaluationError,
    ego_params,
    evaluation_road,
    is_replay,
    loop_settings,
    make_driver_factory,
    scenario_names,
)
from controller.loop.episode import SUMO_POLICY, EpisodeSetup, EpisodeSpec
from controller.loop.scenarios import NO_SCENARIO
from controller.loop.sumo_env import SumoLauncher
from controller.replay.human import HUMAN_POLICY, LogDriver
from controller.replay.log import FRAME_RATE_HZ, ReplayError, ReplayLog, highd_logs, ngsim_logs
from controller.replay.takeover import TakeOver, TakeOverRules, take_overs
from controller.replay.traffic import ReplayEpisode, ReplayParams
from datagen.highd import HighdError
from datagen.ngsim import NgsimError

SOURCES = ("highd", "ngsim")


def _selection(cfg: DictConfig) -> tuple:
    """What the logs and take-overs depend on (the cache's key)."""
    source = OmegaConf.select(cfg, "source.name")
    src = cfg.get("source") or {}
    pick = src.get("recordings") if source == "highd" else src.get("files")
    merged = OmegaConf.to_container(src.get("merged_lanes") or {}) if source == "ngsim" else {}
    t = cfg.traffic
    return (
        str(source),
        str(cfg.get("raw_dir")),
        tuple(pick) if pick else None,
        tuple(sorted(merged.items())),
        float(t.default_width_m),
        str(t.ego),
        float(t.take_over_s),
        float(t.min_drive_s),
        int(t.max_egos),
        int(cfg.perception.history_frames),
    )


@functools.cache
def _logs_and_take_overs(key: tuple) -> tuple[list[ReplayLog], list[TakeOver]]:
    source, raw_dir, pick, merged, width, ego, before, after, max_egos, history = key
    if source not in SOURCES:
        raise ReplayError(f"traffic=replay needs source=highd or source=ngsim, got source={source}")
    if raw_dir == "None":
        raise ReplayError(f"traffic=replay source={source} needs raw_dir=DIR, the folder of the raw files")
    folder = Path(raw_dir)
    if not folder.is_dir():
        raise ReplayError(f"raw_dir '{raw_dir}' is not a folder: give the folder holding the raw files")
    if source == "highd":
        logs = highd_logs(folder, [int(r) for r in pick] if pick else None)
    else:
        logs = ngsim_logs(folder, list(pick) if pick else None, dict(merged), width)
    rules = TakeOverRules(
        ego=ego, take_over_s=before, min_drive_s=after, max_egos=max_egos, history_frames=history
    )
    return logs, take_overs(logs, rules)


def replay_take_overs(cfg: DictConfig) -> tuple[list[ReplayLog], list[TakeOver]]:
    """The run's logs and take-overs; a one-line :class:`EvaluationError` on bad input (nothing written)."""
    try:
        return _logs_and_take_overs(_selection(cfg))
    except (HighdError, NgsimError, ReplayError) as exc:
        raise EvaluationError(str(exc)) from None


def take_over_names(*, _root_: DictConfig) -> list[str]:
    """The names of the run's take-overs: its ``flows`` (the resolver ``replay_take_overs``)."""
    return [o.name for o in replay_take_overs(_root_)[1]]


if not OmegaConf.has_resolver("replay_take_overs"):
    OmegaConf.register_new_resolver("replay_take_overs", take_over_names)


def check_replay(cfg: DictConfig) -> None:
    """The replay's settings and inputs (one line each), before SUMO starts and before
    :func:`controller.experiment.config.validate` (the run's flows are the take-overs): source,
    raw_dir, its recordings, the ego, the mode."""
    if not is_replay(cfg):
        return
    if cfg.gui:
        raise EvaluationError("gui=true is not available with traffic=replay yet: run without gui=true")
    if cfg.get("dataset_out"):
        raise EvaluationError(
            "dataset_out is not available with traffic=replay yet: run without dataset_out="
        )
    if scenario_names(cfg) != [NO_SCENARIO]:
        raise EvaluationError(
            f"traffic=replay plays the recording as it is: no scripted scenario ({scenario_names(cfg)}); "
            "run without scenario= / suite=scenarios"
        )
    replay_take_overs(cfg)
    replay_params(cfg)


def replay_params(cfg: DictConfig) -> ReplayParams:
    t = cfg.traffic
    try:
        return ReplayParams(
            mode=str(t.mode),
            departure_m=float(t.departure_m),
            reactive_behind_m=float(t.reactive_behind_m),
            road_margin_m=float(t.road_margin_m),
            idm=tuple((str(k), v) for k, v in OmegaConf.to_container(t.idm).items()),
        )
    except ValueError as exc:
        raise EvaluationError(str(exc)) from None


def take_over_of(cfg: DictConfig, name: str) -> tuple[ReplayLog, TakeOver]:
    logs, overs = replay_take_overs(cfg)
    over = next((o for o in overs if o.name == name), None)
    if over is None:
        raise EvaluationError(
            f"no take-over '{name}' in the replay of {cfg.raw_dir}: choose from {[o.name for o in overs]}"
        )
    return next(log for log in logs if log.name == over.log), over


def replay_road(cfg: DictConfig, log: ReplayLog):
    """The log's lanes, the road run on past its end by ``road_margin_m``, at conf/road's speed limit (the
    network's lane speed: the ``sumo`` ego's desired speed is v_ref as in SUMO's own traffic)."""
    return replace(
        log.road,
        length=log.road.length + float(cfg.traffic.road_margin_m),
        speed_limit=float(cfg.road.speed_limit),
    )


def plot_road(cfg: DictConfig):
    """The road the report's plots draw: the evaluation's, or a replay's first log's lanes."""
    if not is_replay(cfg):
        return evaluation_road(cfg)
    logs, overs = replay_take_overs(cfg)
    return replay_road(cfg, next(log for log in logs if log.name == overs[0].log))


def replay_setup(cfg: DictConfig, policy: str, name: str, pins: dict | None = None) -> EpisodeSetup:
    """``policy`` on take-over ``name``: the log's road and traffic, the ego in the taken-over vehicle's
    place for its remaining log time (or ``duration`` if shorter)."""
    log, over = take_over_of(cfg, name)
    road = replay_road(cfg, log)
    log = replace(log, road=road)
    track = log.tracks[over.vid]
    steps = min(int(round(float(cfg.duration) * FRAME_RATE_HZ)), track.last - over.frame)
    sumo = instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args))
    ego = ego_params(cfg, sumo_drives=True)
    params = replay_params(cfg)
    history = int(cfg.perception.history_frames)
    context = float(cfg.loop.context_range)

    def make_env(launcher: SumoLauncher) -> ReplayEpisode:
        return ReplayEpisode(log, over, sumo, ego, params, history, over.frame + steps, context, launcher)

    if policy == HUMAN_POLICY:
        make_driver = lambda: LogDriver(track, over.frame, road)  # noqa: E731 - one line, as the others
    elif policy == SUMO_POLICY:
        make_driver = None
    else:
        make_driver = make_driver_factory(cfg, policy, road, pins)
    spec = EpisodeSpec(
        flow=None,
        seed=0,
        duration=steps / FRAME_RATE_HZ,
        policy=policy,
        warmup_time=0.0,
        traffic_tail_s=0.0,
    )
    return EpisodeSetup(
        spec=spec,
        road=road,
        sumo=sumo,
        ego=ego,
        **loop_settings(cfg),
        make_driver=make_driver,
        make_env=make_env,
    )


def take_over_record(cfg: DictConfig, name: str) -> dict:
    """What an episode record says of its take-over."""
    log, over = take_over_of(cfg, name)
    return {
        "source": log.source,
        "log": log.name,
        "ego_id": over.vid,
        "take_over_frame": over.frame,
        "take_over_s": over.time_s,
        "mode": str(cfg.traffic.mode),
    }
