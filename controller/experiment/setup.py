"""One episode's setup from the evaluation's config (conf/evaluate.yaml): road, SUMO options, random
slow-downs, ego, loop settings, perception, the lane-change anticipation's trigger, the policy's driver
and the scenario, as the evaluation's jobs and the tests build them alike."""

from __future__ import annotations

from hydra.utils import instantiate
from omegaconf import DictConfig

from controller.experiment.config import (
    ego_params,
    evaluation_road,
    is_replay,
    loop_settings,
    make_driver_factory,
    make_scenario,
    warmup_time,
)
from controller.loop.episode import SUMO_POLICY, EpisodeSetup, EpisodeSpec
from controller.loop.scenarios import NO_SCENARIO
from datagen.scenario import Flow


def episode_setup(
    cfg: DictConfig,
    policy: str,
    flow: str | Flow,
    seed: int,
    scenario: str = NO_SCENARIO,
    *,
    duration: float | None = None,
    warmup: float | None = None,
    scripted: tuple = (),
    pins: dict | None = None,
) -> EpisodeSetup:
    """``policy`` on ``flow`` (a name of ``cfg.flow_defs``, or a :class:`Flow`) and ``seed``, with
    ``scenario``'s scripted event. ``duration`` (s, default ``cfg.duration``) and ``warmup`` (s of
    traffic before the ego enters; default :func:`warmup_time`) and ``scripted`` vehicles inserted with
    the ego are for the tests' short episodes; ``pins``: the checkpoints' digests a run recorded
    (:func:`controller.experiment.config.make_predictor`)."""
    if is_replay(cfg):  # a take-over of a recording (controller/experiment/replay.py)
        from controller.experiment.replay import replay_setup

        return replay_setup(cfg, policy, str(flow), pins)
    road = evaluation_road(cfg)
    if isinstance(flow, str):
        flow = Flow.from_config(flow, cfg.flow_defs[flow])
    spec = EpisodeSpec(
        flow=flow,
        seed=int(seed),
        duration=float(cfg.duration if duration is None else duration),
        policy=policy,
        warmup_time=warmup_time(cfg, road) if warmup is None else float(warmup),
        traffic_tail_s=float(cfg.evaluation.traffic_tail_s),
        scripted=tuple(scripted),
        scenario=make_scenario(cfg, scenario),  # None: no scripted event
    )
    return EpisodeSetup(
        spec=spec,
        road=road,
        sumo=instantiate(cfg.sumo, extra_args=tuple(cfg.sumo.extra_args)),
        ego=ego_params(cfg),
        **loop_settings(cfg),
        make_driver=None if policy == SUMO_POLICY else make_driver_factory(cfg, policy, road, pins),
        reaction=instantiate(cfg.reaction) if spec.scenario is not None else None,
    )
