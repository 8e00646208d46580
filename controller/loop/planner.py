"""Your own planner in the closed loop: a :class:`Planner` maps what the ego perceives to its inputs
(acceleration and steering angle), and :class:`PlannerDriver` runs it the way
:class:`controller.loop.driver.MPCDriver` runs the paper's controller: the bicycle-model plant integrates
the planner's inputs each 0.1 s step and the episode places the ego where the plant says.

A planner is selected by ``_target_`` in a policy entry ``planners.<name>`` of the evaluation's config
(conf/planner/*.yaml; docs/extending.md, Your own planner).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from controller.loop.driver import StepInfo
from controller.loop.perception import LaneNeighbours, Perception
from controller.loop.scene import PerceivedScene
from controller.mpc.vehicle import N_INPUT, BicyclePlant, Input, State, VehicleParams
from datagen.road import Road


@dataclass(frozen=True, kw_only=True)
class PlannerScene:
    """What a planner sees at one step."""

    X: np.ndarray  # the ego's bicycle state [x (m), y (m), phi (rad), u (m/s), v (m/s), omega (rad/s)]
    u_prev: np.ndarray  # [a (m/s^2), delta (rad)] applied over the last step
    lane: int  # the ego's lane index (0 = rightmost; Road.lane_of)
    scene: PerceivedScene  # every perceived vehicle's 3 s history (the ego included), as the predictors get it
    nbrs: LaneNeighbours  # leader and follower of the own (0), left (+1) and right (-1) lane
    road: Road
    dt: float  # s, the step


@dataclass(frozen=True)
class Plan:
    """A planner's inputs for the next step, and the lane it is heading for (-1: not said)."""

    a: float  # m/s^2, longitudinal acceleration
    delta: float  # rad, front steering angle (left positive)
    target_lane: int = -1


class Planner(ABC):
    """Scene in, acceleration and steering out; built once per episode."""

    name = "planner"

    def reset(self, X0: np.ndarray) -> None:  # noqa: B027 - optional, not abstract
        """The planner takes the ego over in state ``X0`` (optional)."""

    @abstractmethod
    def plan(self, s: PlannerScene) -> Plan: ...


class PlannerDriver:
    """A :class:`Planner` driving the ego: the plant integrates its inputs, clipped to ``a_min..a_max``
    and ``|delta| <= delta_max``. The episode and its hooks see it as they see an MPCDriver (``X``,
    ``u_prev``, no predictions, no NMPC plan)."""

    def __init__(
        self,
        planner: Planner,
        vehicle: VehicleParams,
        road: Road,
        dt: float,
        a_min: float,
        a_max: float,
        delta_max: float,
    ) -> None:
        self.planner, self.road, self.dt = planner, road, dt
        self.a_min, self.a_max, self.delta_max = a_min, a_max, delta_max
        self.plant = BicyclePlant(vehicle, dt)
        self.last_predictions: dict[int, np.ndarray] = {}
        self.last_baseline: dict[int, np.ndarray] = {}
        self.last_modes: dict = {}
        self.last_envelopes: dict = {}
        self.last_control = None

    @property
    def X(self) -> np.ndarray:
        return self.plant.X

    def reset(self, X0: np.ndarray) -> None:
        self.plant.reset(X0)
        self.u_prev = np.zeros(N_INPUT)
        self.target_lane = int(self.road.lane_of(self.X[State.y]))
        self.planner.reset(self.plant.X.copy())

    def step(self, perception: Perception, nbrs: LaneNeighbours) -> StepInfo:
        lane = int(self.road.lane_of(self.X[State.y]))
        s = PlannerScene(
            X=self.X.copy(),
            u_prev=self.u_prev.copy(),
            lane=lane,
            scene=perception.scene(),
            nbrs=nbrs,
            road=self.road,
            dt=self.dt,
        )
        plan = self.planner.plan(s)
        if not (math.isfinite(plan.a) and math.isfinite(plan.delta)):
            raise ValueError(f"planner {self.planner.name}: non-finite inputs a={plan.a}, delta={plan.delta}")
        U = np.array(
            [np.clip(plan.a, self.a_min, self.a_max), np.clip(plan.delta, -self.delta_max, self.delta_max)]
        )
        self.plant.step(U)
        self.u_prev = U
        target = plan.target_lane if plan.target_lane >= 0 else self.target_lane
        l_sw, self.target_lane = int(np.sign(target - self.target_lane)), target  # a new target: a decision
        return StepInfo(l_sw=l_sw, target_lane=target, delta=float(U[Input.delta]))
