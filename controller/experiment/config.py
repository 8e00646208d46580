"""The evaluation's config (conf/evaluate.yaml): its checks, and the objects built from it.

:func:`validate` runs every check that can fail before SUMO starts (flows, policies, numbers, the
checkpoint) and raises :class:`EvaluationError` with one line; :func:`evaluation_road`,
:func:`warmup_time`, :func:`ego_params`, :func:`make_predictor`, :func:`make_driver_factory` and
:func:`make_scenario` build an episode's road, traffic timing, ego, predictors, MPC drivers and scripted
event from it. Importing this module registers the resolvers the config uses (``csv``, ``neg``,
``ratio``, ``scenario_csv``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.experiment.paired import known_metrics
from controller.experiment.report import SUMMARY_KEYS
from controller.loop.driver import MPCDriver
from controller.loop.ego import EgoParams
from controller.loop.episode import SUMO_POLICY
from controller.loop.events import EVENT_KEYS
from controller.loop.planner import Planner, PlannerDriver
from controller.loop.plugins import load_plugins
from controller.loop.scenarios import NO_SCENARIO, Scenario
from controller.mpc.control import LaneChangeController
from controller.mpc.decision import LaneChangeDecision
from controller.replay.human import HUMAN_POLICY
from datagen.files import output_dir_problem
from datagen.perturbations import Perturbations
from datagen.road import Road
from datagen.scenario import MAX_SEED


def _csv(xs) -> str:
    """A list as Hydra's sweep syntax ``a,b,c``; a single value (``seeds=1001``) as itself, so that Hydra
    composes and :func:`validate` refuses it in one line."""
    return ",".join(str(x) for x in xs) if OmegaConf.is_list(xs) or isinstance(xs, list | tuple) else str(xs)


if not OmegaConf.has_resolver("csv"):
    OmegaConf.register_new_resolver("csv", _csv)
if not OmegaConf.has_resolver("neg"):
    OmegaConf.register_new_resolver("neg", lambda x: -float(x))
if not OmegaConf.has_resolver("ratio"):
    OmegaConf.register_new_resolver("ratio", lambda a, b: float(a) / float(b))
if not OmegaConf.has_resolver("scenario_csv"):  # the sweep's scenarios: a suite's list, else the one chosen
    OmegaConf.register_new_resolver(
        "scenario_csv", lambda names, chosen: ",".join(str(x) for x in names or [chosen])
    )


class EvaluationError(ValueError):
    """Bad evaluation input, reported as one line before any SUMO starts."""


def check_group_overrides(overrides: list[str], config_dir: Path) -> None:
    """Every config-group choice on the command line (``control=time_gap``, ``suite=full``, each value of
    a sweep) names a file of ``config_dir``; a one-line :class:`EvaluationError` otherwise, before Hydra
    composes (whose own message spans a dozen lines). Hydra's own groups (``hydra/...``, e.g. a launcher
    from a plugin) and command-line flags are left to Hydra."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    args = [a for a in overrides if not a.startswith("-")]
    try:
        parsed = OverridesParser.create().parse_overrides(args)
    except HydraException as exc:
        raise EvaluationError(str(exc).splitlines()[0]) from None
    for o in parsed:
        group = o.key_or_group
        if o.is_delete() or group.startswith("hydra") or not (config_dir / group).is_dir():
            continue
        values = list(o.sweep_string_iterator()) if o.is_sweep_override() else [o.get_value_element_as_str()]
        options = sorted(f.stem for f in (config_dir / group).glob("*.yaml"))
        for v in values:
            if v not in options:
                raise EvaluationError(f"unknown {group}={v}: choose from {options} (conf/{group}/*.yaml)")


def mpc_policies(cfg: DictConfig) -> list[str]:
    """The policies the MPC drives, each with its predictor (``predictors.<policy>``)."""
    return [p for p in cfg.policies if p not in (SUMO_POLICY, HUMAN_POLICY) and p not in planner_policies(cfg)]


def is_replay(cfg: DictConfig) -> bool:
    """``traffic=replay``: the ego in a replayed recording (controller/experiment/replay.py)."""
    return str(OmegaConf.select(cfg, "traffic.kind", default="sumo")) == "replay"


def planner_policies(cfg: DictConfig) -> list[str]:
    """The policies a :class:`controller.loop.planner.Planner` drives (``planners.<policy>``)."""
    return sorted(cfg.get("planners") or {})


BOOLEAN_KEYS = ("resume", "progress", "gui", "gui_keep_open")
"""Switches that take ``true`` or ``false`` only (a string such as ``no`` would read as true)."""
LIST_KEYS = ("flows", "policies", "seeds")
"""The lists a run sweeps."""


def check_kinds(cfg: DictConfig) -> None:
    """The switches are booleans and the swept keys lists (one line each, with the form to use)."""
    for key in BOOLEAN_KEYS:
        v = cfg.get(key)
        if not isinstance(v, bool):
            raise EvaluationError(f"{key} must be true or false, got '{v}': e.g. {key}=true")
    for key in LIST_KEYS:
        v = cfg.get(key)
        if not (OmegaConf.is_list(v) or isinstance(v, list)):  # a list, or a resolver's (a replay's flows)
            raise EvaluationError(f"{key} must be a list, got {key}={v}: write {key}=[{v}]")


def check_duration(cfg: DictConfig) -> None:
    """``duration``: a positive number of seconds, at most ``evaluation.max_duration_s``."""
    try:
        duration = float(cfg.duration)
    except (TypeError, ValueError):
        raise EvaluationError(f"duration must be a number of seconds, got '{cfg.duration}'") from None
    if not duration > 0 or not math.isfinite(duration):
        raise EvaluationError(
            f"duration must be a positive number of seconds, got {cfg.duration}: e.g. duration=120"
        )
    longest = float(cfg.evaluation.max_duration_s)
    if duration > longest:
        raise EvaluationError(
            f"duration={cfg.duration} s is longer than evaluation.max_duration_s={longest:g} s: "
            f"choose a shorter duration, e.g. duration=120, or raise evaluation.max_duration_s"
        )


def launcher_jobs(cfg: DictConfig, episodes: int) -> tuple[int, str | None]:
    """The joblib launcher's ``n_jobs`` checked (a whole number >= 1, one-line :class:`EvaluationError`)
    and capped at the number of episodes (more workers than episodes would only start idle processes):
    ``(n_jobs to use, a note for the user or None)``. ``(0, None)`` for a launcher without ``n_jobs``."""
    launcher = OmegaConf.select(cfg, "hydra.launcher")
    if launcher is None:
        try:
            launcher = HydraConfig.get().launcher
        except Exception:  # noqa: BLE001 - not under Hydra
            return 0, None
    if "n_jobs" not in launcher:
        return 0, None
    n = launcher.n_jobs
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise EvaluationError(
            f"hydra.launcher.n_jobs must be a whole number of parallel episodes >= 1, got {n}: "
            "e.g. hydra.launcher.n_jobs=2"
        )
    if n > episodes:
        return episodes, f"hydra.launcher.n_jobs={n}: {episodes} episode(s), so {episodes} worker(s)"
    return n, None


def validate(cfg: DictConfig) -> None:
    """Every check that can fail before SUMO starts: flows, policies, seeds (each listed once), numbers,
    the output folders, the checkpoint (a replay's recording first:
    :func:`controller.experiment.replay.check_replay`)."""
    check_kinds(cfg)
    known_policies = check_sweep(cfg)
    check_duration(cfg)
    launcher_jobs(cfg, 1)
    for key in ("out_dir", "figures_dir"):
        if cfg.get(key) is not None:
            problem = output_dir_problem(str(cfg[key]), key)
            if problem is not None:
                raise EvaluationError(problem)
    check_consistency(cfg)
    checked_on_construction = (
        "clips",
        "animation",
        "gui_view",
        "prediction",
        "prediction_fallbacks",
        "anticipation",
    )
    for key in checked_on_construction:
        build_checked(cfg[key])
    check_policy_settings(cfg, known_policies)
    check_report(cfg, known_policies)
    check_dataset_out(cfg)
    if cfg.gui and not os.environ.get("DISPLAY"):
        raise EvaluationError("gui=true needs a display (DISPLAY is not set): run without gui=true")
    check_scenarios(cfg)
    check_planners(cfg)
    check_predictors(cfg)


def check_sweep(cfg: DictConfig) -> list[str]:
    """The swept lists: flows and policies known, seeds in range, each listed once and none empty (one
    line each); returns the known policies."""
    check_flows(cfg)
    known_policies = [SUMO_POLICY, *sorted(cfg.predictors), *planner_policies(cfg)]
    if is_replay(cfg):
        known_policies.append(HUMAN_POLICY)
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
    return known_policies


def check_flows(cfg: DictConfig) -> None:
    """The flows are defined (a replay's are its take-overs, read from its recording)."""
    known_flows = sorted(cfg.flow_defs)
    if not cfg.flows:
        raise EvaluationError(f"flows is empty: choose from {known_flows}")
    for f in cfg.flows if not is_replay(cfg) else ():
        if f not in cfg.flow_defs:
            raise EvaluationError(f"unknown flow '{f}': choose from {known_flows} (conf/flow/*.yaml)")


def check_policy_settings(cfg: DictConfig, known_policies: list[str]) -> None:
    """``policy_settings``: each names a predictor policy (``predictors.<policy>``; one the run does not
    drive is ignored), and its groups build (one line each)."""
    for policy in cfg.get("policy_settings") or {}:
        if policy not in cfg.predictors:
            raise EvaluationError(
                f"policy_settings.{policy}: not an MPC policy (choose from {sorted(cfg.predictors)}; "
                f"every policy: {known_policies})"
            )
        own = policy_config(cfg, str(policy))
        for key in POLICY_SETTING_GROUPS:
            build_checked(own[key])


def check_predictors(cfg: DictConfig) -> None:
    """Every MPC policy's predictor builds (the CS-LSTM's checkpoint loaded and checked) and, with a
    margin, has its validation RMSE (or, with ``margin=risk``, its equal-risk margins at ``prediction.risk``)
    stored."""
    for p in mpc_policies(cfg):
        predictor = make_predictor(cfg, p)
        prediction = policy_config(cfg, p).prediction
        margin = prediction.margin
        if margin != "none":
            try:
                if margin == "risk":
                    predictor.risk_margins(float(prediction.risk))
                else:
                    predictor.calibrated()
            except ValueError as exc:
                raise EvaluationError(f"prediction.margin={margin}: {exc}") from None


def scenario_names(cfg: DictConfig) -> list[str]:
    """The scenarios the run sweeps: a suite's ``scenarios`` list, else the one ``scenario=`` chose."""
    names = cfg.get("scenarios")
    return [str(n) for n in names] if names else [str(cfg.scenario.name)]


def scenario_node(cfg: DictConfig, name: str) -> DictConfig:
    """The definition of scenario ``name``: ``scenario_defs.<name>`` (a suite's), else ``scenario`` when it
    is that one; a one-line :class:`EvaluationError` otherwise."""
    defs = cfg.get("scenario_defs") or {}
    if name in defs:
        return defs[name]
    if str(cfg.scenario.name) == name:
        return cfg.scenario
    known = sorted({*defs, str(cfg.scenario.name)})
    raise EvaluationError(
        f"unknown scenario '{name}' in scenarios: choose from {known}, or run one with scenario={name} "
        "(conf/scenario/*.yaml)"
    )


def make_scenario(cfg: DictConfig, name: str) -> Scenario | None:
    """The scripted event of scenario ``name`` (None: ``none``, today's traffic as it is)."""
    if name == NO_SCENARIO:
        return None
    return build_checked(scenario_node(cfg, name), _convert_="all")


def check_scenarios(cfg: DictConfig) -> None:
    """Each scenario of the run named once, defined, and its values valid (one line), and the reaction's."""
    names = scenario_names(cfg)
    twice = [n for i, n in enumerate(names) if n in names[:i]]
    if twice:
        raise EvaluationError(f"scenarios lists {twice[0]} twice: each runs once")
    for name in names:
        sc = make_scenario(cfg, name)
        if sc is not None and sc.name != name:
            raise EvaluationError(
                f"scenario_defs.{name} is named '{sc.name}': the key and its name must agree"
            )
    if any(n != NO_SCENARIO for n in names):
        build_checked(cfg.reaction)


def check_consistency(cfg: DictConfig) -> None:
    """The values several config groups must agree on and that are set independently (one line naming both
    keys where they do not). Shared values (T, T_s, b, the frame rate, the history) are interpolated from
    one place in conf/, and the CS-LSTM checks its sidecar against them when it loads."""
    if float(cfg.loop.context_range) < float(cfg.perception.track_range):
        raise EvaluationError(
            f"loop.context_range={cfg.loop.context_range} must cover "
            f"perception.track_range={cfg.perception.track_range}"
        )


def check_report(cfg: DictConfig, known_policies: list[str]) -> None:
    """The paired statistics' policies and metric names (``report``), and its numbers."""
    for pair in cfg.report.pairs:
        if len(pair) != 2 or any(p not in known_policies for p in pair):
            raise EvaluationError(
                f"report.pairs: {list(pair)} is not a pair of policies from {known_policies}"
            )
    dt = float(cfg.sumo.step_length)
    known = known_metrics(
        (*SUMMARY_KEYS, *EVENT_KEYS), [f"{h * dt:g}s" for h in cfg.loop.score_horizons_frames]
    )
    for m in cfg.report.metrics or []:
        if m not in known:
            raise EvaluationError(f"unknown metric '{m}' in report.metrics: choose from {known}")
    if not 0 < float(cfg.report.confidence_level) < 1 or int(cfg.report.n_resamples) < 1:
        raise EvaluationError(
            f"report: need 0 < confidence_level < 1 and n_resamples >= 1, got {cfg.report.confidence_level}, "
            f"{cfg.report.n_resamples}"
        )
    if cfg.report.method not in ("BCa", "percentile", "basic"):
        raise EvaluationError(
            f"report.method '{cfg.report.method}': choose from ['BCa', 'percentile', 'basic']"
        )


def paired_params(cfg: DictConfig):
    """The paired statistics' settings (``report``: :class:`controller.experiment.paired.PairedParams`)."""
    return instantiate(cfg.report, _convert_="all")


def check_dataset_out(cfg: DictConfig) -> None:
    """``dataset_out`` (when set) is a folder the recorder's writer may replace, in a known format, apart
    from ``out_dir`` (neither inside the other), and holds no dataset but one this ``out_dir``'s runs
    wrote (a second run into the same ``dataset_out`` would replace the first's episodes)."""
    if not cfg.get("dataset_out"):
        return
    from datagen.dataset import FORMATS, META_FILE
    from datagen.job import ConfigError, check_out_dir

    if cfg.dataset.format not in FORMATS:
        raise EvaluationError(f"unknown dataset.format '{cfg.dataset.format}': use one of {list(FORMATS)}")
    data, out = Path(str(cfg.dataset_out)).resolve(), Path(str(cfg.out_dir)).resolve()
    if data == out or out in data.parents or data in out.parents:
        raise EvaluationError(
            f"dataset_out '{cfg.dataset_out}' and out_dir '{cfg.out_dir}' overlap (the same folder, or one "
            "inside the other): choose a dataset_out= outside out_dir"
        )
    try:
        check_out_dir(Path(str(cfg.dataset_out)))
    except ConfigError as exc:
        raise EvaluationError(str(exc).replace("out_dir", "dataset_out")) from None
    meta_path = data / META_FILE
    if meta_path.is_file():
        try:
            source = json.loads(meta_path.read_text()).get("out_dir")
        except (OSError, ValueError, AttributeError):
            source = None
        if source != str(out):
            raise EvaluationError(
                f"dataset_out '{cfg.dataset_out}' holds a dataset that "
                + (f"the evaluation into '{source}' wrote" if source else "no run of this out_dir wrote")
                + ": replacing it would lose its episodes; choose another dataset_out=, or remove it first"
            )


def make_predictor(cfg: DictConfig, policy: str, pins: dict | None = None):
    """The predictor of ``policy`` (``predictors.<policy>``), the ``plugins`` imported first; with ``pins``
    (``{path: SHA-256}``, the checkpoints a run recorded at its start,
    :attr:`controller.experiment.run.RunIdentity.checkpoints`), it reads exactly those bytes (another
    file there is refused in one line)."""
    checked_plugins(cfg)
    node = cfg.predictors[policy]
    extra = {}
    for key in ("checkpoint", "calibration"):
        if pins and node.get(key) is not None and pins.get(str(node[key])) is not None:
            extra["sha256"] = pins[str(node[key])]
    return build_checked(node, **extra)


def make_planner(cfg: DictConfig, policy: str):
    """The planner of ``policy`` (``planners.<policy>``), the ``plugins`` imported first."""
    checked_plugins(cfg)
    return build_checked(cfg.planners[policy])


def checked_plugins(cfg: DictConfig) -> None:
    """:func:`controller.loop.plugins.load_plugins` of ``plugins``; its one-line error an EvaluationError."""
    try:
        load_plugins(cfg.get("plugins"))
    except ValueError as exc:
        raise EvaluationError(str(exc)) from None


def check_planners(cfg: DictConfig) -> None:
    """Every planner policy of the run builds, and is a :class:`controller.loop.planner.Planner` (one line)."""
    for p in cfg.policies:
        if p in planner_policies(cfg) and not isinstance(make_planner(cfg, p), Planner):
            raise EvaluationError(
                f"planners.{p}: {cfg.planners[p]._target_} is not a controller.loop.planner.Planner"
            )


def build_checked(node: DictConfig, **kwargs):
    """``instantiate(node, **kwargs)``; the one-line ValueError its class raises (Hydra wraps it) as an
    :class:`EvaluationError`."""
    try:
        return instantiate(node, **kwargs)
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


def make_driver_factory(
    cfg: DictConfig,
    policy: str,
    road: Road,
    pins: dict | None = None,
    driver_class: type[MPCDriver] = MPCDriver,
):
    """A function that builds a fresh driver of ``policy`` (one per episode): a ``driver_class``
    (:class:`MPCDriver`, or a subclass of it) with the policy's predictor, or a :class:`PlannerDriver` with
    its planner (``planners.<policy>``); ``pins``: the checkpoints' digests the run recorded
    (:func:`make_predictor`)."""
    if policy in planner_policies(cfg):
        return lambda: PlannerDriver(
            make_planner(cfg, policy),
            instantiate(cfg.vehicle),
            road,
            float(cfg.sumo.step_length),
            a_min=float(cfg.control.a_min),
            a_max=float(cfg.control.a_max),
            delta_max=math.radians(float(cfg.control.delta_max_deg)),
        )

    own = policy_config(cfg, policy)  # the policy's own settings (policy_settings) over the run's

    def make():
        vehicle = instantiate(cfg.vehicle)
        predictor = make_predictor(cfg, policy, pins)
        predictor.keep_modes = bool(cfg.gui) and bool(cfg.gui_view.draw_modes)  # sumo-gui draws them
        baseline = predictor if policy == "frozen_time" else make_predictor(cfg, "frozen_time", pins)
        return driver_class(
            predictor=predictor,
            decision=LaneChangeDecision(instantiate(own.decision), road),
            controller=LaneChangeController(instantiate(own.control), vehicle, road),
            vehicle=vehicle,
            road=road,
            ego=ego_params(cfg, sumo_drives=False),
            settle_tol_y=float(cfg.loop.settle_tol_y),
            baseline=baseline,  # frozen time, scored beside the policy's predictor on the same scenes
            prediction=instantiate(own.prediction),  # how the predictions enter the lane envelopes
        )

    return make


POLICY_SETTING_GROUPS = ("prediction", "control", "decision")
"""The config groups a policy may set for itself in ``policy_settings`` (each MPC policy at its own tuned
setting, docs/evaluation.md)."""


def policy_config(cfg: DictConfig, policy: str) -> DictConfig:
    """``cfg`` with ``policy_settings.<policy>`` (``{prediction: {...}, control: {...}, decision: {...}}``)
    merged over the run's groups: what that policy's driver is built from; ``cfg`` itself where the policy
    sets nothing. A group other than :data:`POLICY_SETTING_GROUPS`, or a key the group does not have, is a
    one-line :class:`EvaluationError`."""
    own = (cfg.get("policy_settings") or {}).get(policy)
    if not own:
        return cfg
    groups = [str(g) for g in own]
    bad = [g for g in groups if g not in POLICY_SETTING_GROUPS]
    if bad:
        raise EvaluationError(
            f"policy_settings.{policy}.{bad[0]}: a policy sets only {list(POLICY_SETTING_GROUPS)} for itself"
        )
    for g in groups:
        unknown = [str(k) for k in own[g] if k not in cfg[g]]
        if unknown:
            raise EvaluationError(
                f"policy_settings.{policy}.{g}.{unknown[0]}: {g} has no such key (known: {sorted(cfg[g])})"
            )
    merged = OmegaConf.merge(cfg, {g: own[g] for g in groups})
    assert isinstance(merged, DictConfig)
    return merged


def loop_settings(cfg: DictConfig) -> dict:
    """The :class:`~controller.loop.episode.EpisodeSetup` fields every episode takes from the run's config
    alike, in SUMO's traffic or in a replayed log: the slow-downs, the loop's settings, the perception and
    the lane-change anticipation's trigger."""
    return {
        "perturbations": Perturbations.from_config(cfg.perturbations),
        "loop": instantiate(cfg.loop),
        "perception": instantiate(cfg.perception),
        "anticipation": instantiate(cfg.anticipation),
    }


def ego_params(cfg: DictConfig, sumo_drives: bool = True) -> EgoParams:
    d = OmegaConf.to_container(cfg.ego, resolve=True)
    d.pop("_target_", None)
    attrs = d.pop("sumo_attributes", {}) or {}
    return EgoParams(**d, sumo_attributes=tuple(attrs.items()) if sumo_drives else ())


def episode_name(flow: str, seed: int, scenario: str = NO_SCENARIO) -> str:
    """An episode's file name in ``out_dir/episodes`` and ``out_dir/traces``: ``<flow>_s<seed>``, with a
    scenario ``<scenario>_<flow>_s<seed>``."""
    return f"{flow}_s{seed}" if scenario == NO_SCENARIO else f"{scenario}_{flow}_s{seed}"


def parallel_jobs() -> int:
    """How many jobs the Hydra launcher runs at once: the joblib launcher's ``n_jobs``; 1 when not under
    Hydra or under Hydra's basic launcher; 2 (some) under a launcher that spreads jobs over workers
    (ray, submitit), which says no number."""
    try:
        launcher = HydraConfig.get().launcher
    except Exception:  # noqa: BLE001 - not under Hydra
        return 1
    if "n_jobs" in launcher:
        return int(launcher.n_jobs or 1)
    return 1 if str(launcher.get("_target_", "")).endswith("BasicLauncher") else 2
