"""The evaluation's config (conf/evaluate.yaml): its checks, and the objects built from it.

:func:`validate` runs every check that can fail before SUMO starts (flows, policies, numbers, the
checkpoint) and raises :class:`EvaluationError` with one line; :func:`evaluation_road`,
:func:`warmup_time`, :func:`ego_params`, :func:`make_predictor` and :func:`make_driver_factory` build
an episode's road, traffic timing, ego, predictors and MPC drivers from it. Importing this module
registers the resolvers the config uses (``csv``, ``neg``, ``ratio``).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.loop.driver import MPCDriver
from controller.loop.episode import SUMO_POLICY
from controller.loop.sumo_env import EgoParams
from controller.mpc.control import LaneChangeController
from controller.mpc.decision import LaneChangeDecision
from datagen.road import Road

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
    check_dataset_out(cfg)
    if cfg.gui and not os.environ.get("DISPLAY"):
        raise EvaluationError("gui=true needs a display (DISPLAY is not set): run without gui=true")
    for p in mpc_policies(cfg):
        make_predictor(cfg, p)  # loads and checks the checkpoint for cslstm


def check_consistency(cfg: DictConfig) -> None:
    """The values several config groups must agree on and that are set independently (one line naming both
    keys where they do not). Shared values (T, T_s, b, the frame rate, the history) are interpolated from
    one place in conf/, and the CS-LSTM checks its sidecar against them when it loads."""
    if float(cfg.loop.context_range) < float(cfg.perception.track_range):
        raise EvaluationError(
            f"loop.context_range={cfg.loop.context_range} must cover "
            f"perception.track_range={cfg.perception.track_range}"
        )


def check_dataset_out(cfg: DictConfig) -> None:
    """``dataset_out`` (when set) is a folder the recorder's writer may replace, in a known format."""
    if not cfg.get("dataset_out"):
        return
    from datagen.dataset import FORMATS
    from datagen.job import ConfigError, check_out_dir

    if cfg.dataset.format not in FORMATS:
        raise EvaluationError(f"unknown dataset.format '{cfg.dataset.format}': use one of {list(FORMATS)}")
    try:
        check_out_dir(Path(str(cfg.dataset_out)))
    except ConfigError as exc:
        raise EvaluationError(str(exc).replace("out_dir", "dataset_out")) from None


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
    ahead = (
        cfg.ego.depart_x
        + (cfg.control.v_max - road.speed_limit) * float(cfg.duration)
        + cfg.evaluation.traffic_ahead_m
    )
    return ahead / road.speed_limit + cfg.evaluation.warmup_margin_s


def make_driver_factory(cfg: DictConfig, policy: str, road: Road):
    """A function that builds a fresh :class:`MPCDriver` of ``policy`` (one per episode)."""

    def make():
        vehicle = instantiate(cfg.vehicle)
        predictor = make_predictor(cfg, policy)
        baseline = predictor if policy == "frozen_time" else instantiate(cfg.predictors.frozen_time)
        return MPCDriver(
            predictor=predictor,
            decision=LaneChangeDecision(instantiate(cfg.decision), road),
            controller=LaneChangeController(instantiate(cfg.control), vehicle, road),
            vehicle=vehicle,
            road=road,
            ego=ego_params(cfg, sumo_drives=False),
            settle_tol_y=float(cfg.loop.settle_tol_y),
            baseline=baseline,  # frozen time, scored beside the policy's predictor on the same scenes
        )

    return make


def ego_params(cfg: DictConfig, sumo_drives: bool = True) -> EgoParams:
    d = OmegaConf.to_container(cfg.ego, resolve=True)
    d.pop("_target_", None)
    attrs = d.pop("sumo_attributes", {}) or {}
    return EgoParams(**d, sumo_attributes=tuple(attrs.items()) if sumo_drives else ())


def episode_name(flow: str, seed: int) -> str:
    """An episode's file name in ``out_dir/episodes`` and ``out_dir/traces``."""
    return f"{flow}_s{seed}"


def parallel_jobs() -> int:
    """How many jobs the Hydra launcher runs at once (1 when not under Hydra)."""
    try:
        return int(HydraConfig.get().launcher.get("n_jobs", 1) or 1)
    except Exception:  # noqa: BLE001 - not under Hydra
        return 1
