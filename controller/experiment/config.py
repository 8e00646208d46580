"""The evaluation's config (conf/evaluate.yaml): its checks, and the objects built from it.

:func:`validate` runs every check that can fail before SUMO starts (flows, policies, numbers, the
checkpoint) and raises :class:`EvaluationError` with one line; :func:`evaluation_road`,
:func:`warmup_time`, :func:`ego_params`, :func:`make_predictor` and :func:`make_driver_factory` build
an episode's road, traffic timing, ego, predictors and MPC drivers from it. Importing this module
registers the resolvers the config uses (``csv``, ``neg``, ``ratio``).
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.loop.driver import MPCDriver
from controller.loop.episode import SUMO_POLICY
from controller.loop.sumo_env import EgoParams
from controller.mpc.control import LaneChangeController
from controller.mpc.decision import LaneChangeDecision
from datagen.files import output_dir_problem
from datagen.road import Road
from datagen.scenario import MAX_SEED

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
    """Every check that can fail before SUMO starts: flows, policies, seeds (each listed once), numbers,
    the output folders, the checkpoint."""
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
    for key in ("flows", "policies", "seeds"):
        values = list(cfg[key])
        twice = [v for i, v in enumerate(values) if v in values[:i]]
        if twice:
            once = ",".join(str(v) for i, v in enumerate(values) if v not in values[:i])
            raise EvaluationError(f"{key} lists {twice[0]} twice: each runs once, e.g. {key}=[{once}]")
    for seed in cfg.seeds:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise EvaluationError(
                f"seeds must be whole numbers from 0 to {MAX_SEED}, got {seed}: e.g. seeds=[1001]"
            )
    try:
        duration = float(cfg.duration)
    except (TypeError, ValueError):
        raise EvaluationError(f"duration must be a number of seconds, got '{cfg.duration}'") from None
    if not duration > 0 or not math.isfinite(duration):
        raise EvaluationError(
            f"duration must be a positive number of seconds, got {cfg.duration}: e.g. duration=120"
        )
    for key in ("out_dir", "figures_dir"):
        if cfg.get(key) is not None:
            problem = output_dir_problem(str(cfg[key]), key)
            if problem is not None:
                raise EvaluationError(problem)
    check_consistency(cfg)
    for key in ("clips", "animation", "gui_view"):  # checked on construction (one line)
        build_checked(cfg[key])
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


def make_predictor(cfg: DictConfig, policy: str):
    return build_checked(cfg.predictors[policy])


def build_checked(node: DictConfig):
    """``instantiate(node)``; the one-line ValueError its class raises (Hydra wraps it) as an
    :class:`EvaluationError`."""
    try:
        return instantiate(node)
    except Exception as exc:  # the config classes raise one-line ValueErrors; Hydra wraps them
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
        predictor.keep_modes = bool(cfg.gui) and bool(cfg.gui_view.draw_modes)  # sumo-gui draws them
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
