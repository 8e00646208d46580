"""A thin Gymnasium environment on the stepped closed-loop episode (docs/extending.md, The Gym environment).

One Gymnasium episode is one :class:`controller.loop.episode.Episode` (SUMO traffic, the perception, the
NMPC and the bicycle plant of the evaluation, built by :func:`controller.experiment.setup.episode_setup`);
:meth:`LaneChangeEnv.step` advances it 0.1 s.

- Action: highway-env's meta-actions, ``Discrete(5)``: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER,
  4 SLOWER. The NMPC executes them: a lane action becomes the target lane in place of the decision's
  choice (:meth:`controller.loop.driver.MPCDriver.choose_lane`; taken, as the decision's, only while the
  ego drives straight in its target lane, and only towards a lane the road has), FASTER / SLOWER step the
  NMPC's reference speed ``v_ref`` through ``target_speeds_mps``. With ``baseline=true`` the action is
  ignored and the paper's MPC decides (Algorithm 1 at ``v_ref``): the MPC policy through the same
  interface, its rewards on the same traffic.
- Observation: the perceived scene as highway-env's Kinematics observation, ``(vehicles_count, 5)``
  rows ``[presence, x, y, vx, vy]``: the ego first (x 0, y its lateral position from the road's middle,
  its velocity), then the nearest perceived vehicles by longitudinal distance, relative to the ego; each
  feature divided by its range (``observation``; lateral ones by the road's width) and clipped to
  [-1, 1]; rows without a vehicle are 0.
- Reward (highway-env's): ``collision_reward * collision + high_speed_reward * clip((u - v_lo) /
  (v_hi - v_lo), 0, 1) + right_lane_reward * (n_lanes - 1 - lane) / (n_lanes - 1)``, mapped to [0, 1]
  with ``normalize_reward`` (conf/gym.yaml ``gym.reward``).
- Termination: a collision (the trace's footprint overlap or SUMO's); truncation: ``duration`` driven.

``gymnasium.make("lanechange-mpc/Highway-v0", overrides=[...])`` composes conf/gym.yaml (the evaluation's
config plus ``gym``) with Hydra overrides; ``LaneChangeEnv(cfg)`` takes a composed config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from pathlib import Path

import gymnasium as gym
import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import DictConfig

from controller.experiment.config import make_driver_factory
from controller.experiment.setup import episode_setup
from controller.loop.driver import MPCDriver, StepInfo
from controller.loop.episode import Episode
from controller.loop.lanes import LaneEnvelope
from controller.loop.trace import TraceRecorder
from controller.mpc.control import LaneChangeController
from controller.mpc.vehicle import State
from datagen.scenario import MAX_SEED

CONF = Path(__file__).resolve().parents[1] / "conf"
ENV_ID = "lanechange-mpc/Highway-v0"
FEATURES = ("presence", "x", "y", "vx", "vy")
"""The observation's columns, as highway-env's Kinematics observation."""


class MetaAction(IntEnum):
    """highway-env's ``DiscreteMetaAction`` (its ``ACTIONS_ALL``)."""

    LANE_LEFT = 0
    IDLE = 1
    LANE_RIGHT = 2
    FASTER = 3
    SLOWER = 4


L_SW = {MetaAction.LANE_LEFT: 1, MetaAction.LANE_RIGHT: -1}
"""The lane actions' ``l_sw``: left is towards the larger lane index (the decision's l_sw = +1)."""


@dataclass(frozen=True)
class RewardParams:
    """highway-env's highway-v0 reward (conf/gym.yaml ``gym.reward``)."""

    collision_reward: float  # reward at a collision
    high_speed_reward: float  # reward at v_hi and above, linear from v_lo
    right_lane_reward: float  # reward in the rightmost lane, linear to 0 in the leftmost
    speed_range_mps: tuple[float, float]  # m/s, (v_lo, v_hi)
    normalize_reward: bool  # map [collision_reward, high_speed_reward + right_lane_reward] to [0, 1]

    def __post_init__(self) -> None:
        lo, hi = self.speed_range_mps
        if not hi > lo:
            raise ValueError(f"gym.reward.speed_range_mps must be increasing, got {self.speed_range_mps}")


@dataclass(frozen=True)
class ObservationParams:
    """The Kinematics observation's size and ranges (conf/gym.yaml ``gym.observation``)."""

    vehicles_count: int  # rows: the ego and the vehicles_count - 1 nearest perceived vehicles
    x_range_m: float  # m, longitudinal distances divided by this
    v_range_mps: float  # m/s, velocities and their differences divided by this

    def __post_init__(self) -> None:
        if self.vehicles_count < 1 or min(self.x_range_m, self.v_range_mps) <= 0:
            raise ValueError(f"gym.observation: need vehicles_count >= 1 and positive ranges, got {self}")


@dataclass(frozen=True)
class GymParams:
    """The environment's settings (conf/gym.yaml ``gym``)."""

    policy: str  # whose predictor feeds the NMPC's lane envelopes: a key of ``predictors``
    flow: str  # a key of ``flow_defs``
    duration_s: float  # s of ego driving per Gymnasium episode (truncation)
    warmup_s: float | None  # s of traffic before the ego enters (None: the evaluation's)
    baseline: bool  # the paper's MPC decides (Algorithm 1), the action is ignored
    target_speeds_mps: tuple[float, ...]  # m/s, the NMPC's reference speeds FASTER / SLOWER step through
    reward: RewardParams
    observation: ObservationParams

    def __post_init__(self) -> None:
        if not self.duration_s > 0 or not self.target_speeds_mps:
            raise ValueError(f"gym: need duration_s > 0 and target_speeds_mps, got {self}")


class CommandedDriver(MPCDriver):
    """The MPC driver executing meta-actions: ``command`` (a :class:`MetaAction`, or None: the decision
    chooses) replaces the decision's lane choice; :meth:`set_speed` the NMPC's reference speed."""

    command: MetaAction | None = None

    def choose_lane(self, env: dict[int, LaneEnvelope], lane: int, info: StepInfo) -> int:
        if self.command is None:
            return super().choose_lane(env, lane, info)
        l_sw = L_SW.get(self.command, 0)
        info.l_sw = l_sw if self.road.has_lane(lane + l_sw) else 0
        return info.l_sw

    def set_speed(self, controller: LaneChangeController) -> None:
        """Drive from now on with ``controller`` (the NMPC at another ``v_ref``), warm-started afresh."""
        if controller is not self.controller:
            controller.reset()
            self.controller = controller


class LaneChangeEnv(gym.Env):
    """The closed loop as a Gymnasium environment (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, cfg: DictConfig | None = None, overrides: list[str] | tuple = ()) -> None:
        if cfg is None:
            with initialize_config_dir(config_dir=str(CONF), version_base=None):
                cfg = compose(config_name="gym", overrides=list(overrides))
        self.cfg = cfg
        self.params: GymParams = instantiate(cfg.gym, _convert_="all")
        if self.params.policy not in cfg.predictors or self.params.flow not in cfg.flow_defs:
            raise ValueError(
                f"gym: policy '{self.params.policy}' / flow '{self.params.flow}' unknown: choose a policy from "
                f"{sorted(cfg.predictors)} (the NMPC executes the actions) and a flow from {sorted(cfg.flow_defs)}"
            )
        self.reward_params, self.obs_params = self.params.reward, self.params.observation
        self.action_space = gym.spaces.Discrete(len(MetaAction))
        shape = (self.obs_params.vehicles_count, len(FEATURES))
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)
        self.episode: Episode | None = None
        self._driver: CommandedDriver | None = None
        self._controllers: dict[float, LaneChangeController] = {}  # the NMPC per reference speed, reused
        self.speed_index = 0

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.close()
        p = self.params
        setup = episode_setup(
            self.cfg,
            p.policy,
            p.flow,
            int(self.np_random.integers(0, MAX_SEED + 1)),  # SUMO's seed, from Gymnasium's
            duration=p.duration_s,
            warmup=p.warmup_s,
        )
        if self._driver is None:  # built once: the NMPC's NLPs and the predictor, reset with each episode
            make = make_driver_factory(self.cfg, p.policy, setup.road, driver_class=CommandedDriver)
            self._driver = make()
            self._controllers[self._driver.controller.params.v_ref] = self._driver.controller
            for v in () if p.baseline else p.target_speeds_mps:
                self._controller(float(v))
        self.road = setup.road
        self.trace = TraceRecorder(setup.loop, setup.sumo.step_length, setup.road, setup.ego.length, setup.ego.width)
        self.episode = Episode(replace(setup, make_driver=lambda: self._driver), (self.trace,))
        self.episode.reset()
        v_ref = float(self.cfg.control.v_ref)
        self.speed_index = int(np.argmin(np.abs(np.asarray(p.target_speeds_mps) - v_ref)))
        self._driver.set_speed(self._controllers[v_ref])
        self._driver.command = None
        return self._observation(), {"sumo_seed": setup.spec.seed}

    def step(self, action):
        action = MetaAction(int(action))
        driver: CommandedDriver = self.episode.driver
        if self.params.baseline:
            driver.command = None
        else:
            driver.command = action
            n = len(self.params.target_speeds_mps)
            if action == MetaAction.FASTER:
                self.speed_index = min(self.speed_index + 1, n - 1)
            elif action == MetaAction.SLOWER:
                self.speed_index = max(self.speed_index - 1, 0)
            self._set_speed(driver)
        view = self.episode.step()
        collision = bool(self.trace.rows[-1]["collision"])
        info = {
            "speed": view.speed,
            "lane": view.lane,
            "target_lane": view.info.target_lane,
            "l_sw": view.info.l_sw,
            "v_ref": driver.controller.params.v_ref,
            "collision": collision,
        }
        return self._observation(), self._reward(view.speed, view.lane, collision), collision, self.episode.done, info

    def close(self) -> None:
        if self.episode is not None:
            self.episode.close()
            self.episode = None

    # ------------------------------------------------------------------ parts
    def _set_speed(self, driver: CommandedDriver) -> None:
        """The NMPC at the current target speed (``baseline``: the config's ``v_ref``, unchanged)."""
        if not self.params.baseline:
            driver.set_speed(self._controller(float(self.params.target_speeds_mps[self.speed_index])))

    def _controller(self, v_ref: float) -> LaneChangeController:
        """The NMPC at reference speed ``v_ref`` (m/s), built once (its NLP, compiled with ``control.codegen``)."""
        if v_ref not in self._controllers:
            d = self._driver
            params = replace(d.controller.params, v_ref=v_ref)
            self._controllers[v_ref] = LaneChangeController(params, d.vehicle, d.road)
        return self._controllers[v_ref]

    def _reward(self, speed: float, lane: int, collision: bool) -> float:
        r, n = self.reward_params, self.road.n_lanes
        lo, hi = r.speed_range_mps
        right = (n - 1 - lane) / (n - 1) if n > 1 else 1.0
        reward = (
            r.collision_reward * collision
            + r.high_speed_reward * float(np.clip((speed - lo) / (hi - lo), 0.0, 1.0))
            + r.right_lane_reward * right
        )
        if r.normalize_reward:
            best = r.high_speed_reward + r.right_lane_reward
            reward = (reward - r.collision_reward) / (best - r.collision_reward)
        return float(reward)

    def _observation(self) -> np.ndarray:
        """The perceived scene as highway-env's Kinematics rows (module docstring)."""
        o, ep = self.obs_params, self.episode
        X = ep.driver.X
        ids, _, lat, lon, speed, _ = ep.perception.scene_members()
        hist = ep.perception.history(list(ids[1:]))  # (n, T, 2) [lat, lon]
        vy = np.nan_to_num((hist[:, -1, 0] - hist[:, -2, 0]) / ep.dt) if len(hist) else np.zeros(0)
        u, v, phi = X[State.u], X[State.v], X[State.phi]
        ego_v = np.array([u * math.cos(phi) - v * math.sin(phi), u * math.sin(phi) + v * math.cos(phi)])
        mid = 0.5 * (self.road.y_min + self.road.y_max)
        rows = [[1.0, 0.0, lat[0] - mid, *ego_v]]  # positions as perceived at the step, the ego's too
        others = np.c_[lon[1:] - lon[0], lat[1:] - lat[0], speed[1:] - ego_v[0], vy - ego_v[1]]
        for i in np.argsort(np.abs(others[:, 0]), kind="stable")[: o.vehicles_count - 1]:
            rows.append([1.0, *others[i]])
        obs = np.zeros((o.vehicles_count, len(FEATURES)))
        obs[: len(rows)] = rows
        obs[:, 1:] /= [o.x_range_m, self.road.y_max - self.road.y_min, o.v_range_mps, o.v_range_mps]
        return np.clip(obs, -1.0, 1.0).astype(np.float32)


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=f"{__name__}:LaneChangeEnv")
