"""The paper's controller as one object that drives the ego each step: predict -> decide -> control -> plant.

:class:`MPCDriver` is built once per episode from a predictor, the lane-change decision (Algorithm 1),
the lane-change NMPC and the bicycle-model plant; :meth:`MPCDriver.step` takes the perception of one
0.1 s step and advances the plant's state, returning what it decided (:class:`StepInfo`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.loop.perception import LaneNeighbours, Neighbour, Perception
from controller.loop.sumo_env import EgoParams
from controller.mpc.control import ControlResult, LaneChangeController
from controller.mpc.decision import EgoLongState, LaneChangeDecision, LaneScene
from controller.mpc.vehicle import N_INPUT, BicyclePlant, Input, State, VehicleParams
from datagen.road import Road


@dataclass
class StepInfo:
    l_sw: int = 0
    costs: dict = field(default_factory=lambda: {-1: math.nan, 0: math.nan, 1: math.nan})
    target_lane: int = -1
    control_fallback: bool = False
    decision_fallback: bool = False
    prediction_fallbacks: int = 0
    delta: float = math.nan


class MPCDriver:
    """The paper's controller: predictor + lane-change decision + lane-change NMPC + bicycle plant.

    Built once per episode; :meth:`reset` to the ego's state when the MPC takes over, then one
    :meth:`step` per 0.1 s. ``X`` is the plant's state, ``u_prev`` the input applied last.
    """

    def __init__(
        self,
        predictor,
        decision: LaneChangeDecision,
        controller: LaneChangeController,
        vehicle: VehicleParams,
        road: Road,
        ego: EgoParams,
        settle_tol_y: float,
        baseline=None,
    ) -> None:
        """``baseline``: a second predictor run on the same targets for the record only (the loop scores
        it beside ``predictor``: frozen time on the very same scenes); it does not drive. Passing the
        predictor itself scores it twice without predicting twice. ``settle_tol_y``: decisions are taken
        only within this lateral distance (m) of the target lane's center."""
        self.predictor, self.decision, self.controller = predictor, decision, controller
        self.baseline = baseline
        self.last_predictions: dict[int, np.ndarray] = {}
        self.last_baseline: dict[int, np.ndarray] = {}
        self.last_modes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        """``{vid: (modes (K, P, 2), probabilities (K,))}`` of the last step, where the predictor keeps
        its maneuver modes (``Predictor.keep_modes``; for drawing them), else empty."""
        self.last_control: ControlResult | None = None
        """The NMPC's solution of the last step: its planned ``trajectory`` and ``inputs``."""
        self.vehicle, self.road, self.ego, self.settle_tol_y = vehicle, road, ego, settle_tol_y
        self.T = decision.params.T
        self.dt = decision.params.T_s
        self.plant = BicyclePlant(vehicle, self.dt)

    @property
    def X(self) -> np.ndarray:
        """The plant's bicycle state ``[x, y, phi, u, v, omega]``."""
        return self.plant.X

    def reset(self, X0: np.ndarray) -> None:
        self.plant.reset(X0)
        self.u_prev = np.zeros(N_INPUT)
        self.a_prev2 = 0.0
        self.target_lane = int(self.road.lane_of(self.X[State.y]))
        self.controller.reset()

    def _long(self, predictions: dict[int, np.ndarray], nb: Neighbour | None) -> np.ndarray | None:
        if nb is None:
            return None
        traj = predictions[nb.vid]
        return np.r_[nb.pos, traj[: self.T, 1]]

    def step(self, perception: Perception, nbrs: LaneNeighbours) -> StepInfo:
        info = StepInfo()
        lane = int(self.road.lane_of(self.X[State.y]))
        # 1. Predict the leaders (left, own, right) and the neighbour lanes' followers.
        wanted = [nb for nb in nbrs.leaders.values() if nb is not None]
        wanted += [nb for off, nb in nbrs.followers.items() if nb is not None and off != 0]
        predictions: dict[int, np.ndarray] = {}
        self.last_predictions, self.last_baseline, self.last_modes = predictions, {}, {}
        if wanted:
            ids = sorted({nb.vid for nb in wanted})
            scene = perception.scene()
            result = self.predictor.predict(scene, np.array(ids))
            info.prediction_fallbacks = int(result.fallbacks)
            predictions = {v: result.positions[i] for i, v in enumerate(ids)}
            self.last_predictions = predictions
            if result.modes is not None:
                self.last_modes = {v: (result.modes[i], result.mode_probs[i]) for i, v in enumerate(ids)}
            if self.baseline is self.predictor:  # the policy's predictor is the baseline: no second call
                self.last_baseline = predictions
            elif self.baseline is not None:
                base = self.baseline.predict(scene, np.array(ids)).positions
                self.last_baseline = {v: base[i] for i, v in enumerate(ids)}
        # 2. Decide (Algorithm 1) only while driving straight in the target lane.
        settled = abs(self.X[State.y] - float(self.road.lane_center(self.target_lane))) < self.settle_tol_y
        if settled:
            scenes = {}
            for off, ln in nbrs.lanes.items():
                lead, foll = nbrs.leaders[off], nbrs.followers[off]
                scenes[ln] = LaneScene(
                    lane=ln,
                    leader_pos=self._long(predictions, lead),
                    leader_length=lead.length if lead else self.ego.length,
                    follower_pos=self._long(predictions, foll) if off != 0 else None,
                    follower_length=foll.length if foll else self.ego.length,
                )
            a_now = self.u_prev[Input.a]
            ego_long = EgoLongState(
                s=self.X[State.x], v=self.X[State.u], a=a_now, j=(a_now - self.a_prev2) / self.dt
            )
            d = self.decision.decide(ego_long, lane, scenes)
            info.l_sw, info.costs, info.decision_fallback = d.l_sw, d.costs, d.fallback
            if d.l_sw != 0:
                self.target_lane = lane + d.l_sw
        info.target_lane = self.target_lane
        # 3. Control towards the target lane's center, minding the nearer of the current and target leaders.
        off_target = self.target_lane - lane
        leaders = [nbrs.leaders.get(0)] + ([nbrs.leaders.get(off_target)] if off_target else [])
        leaders = [nb for nb in leaders if nb is not None]
        lead = min(leaders, key=lambda nb: nb.gap) if leaders else None
        res = self.controller.solve(
            self.X,
            float(self.road.lane_center(self.target_lane)),
            leader_pos=self._long(predictions, lead),
            leader_length=lead.length if lead else self.ego.length,
            u_prev=self.u_prev,
        )
        self.last_control = res
        info.control_fallback = res.fallback
        info.delta = res.delta
        # 4. The plant.
        U = np.array([res.a, res.delta])
        self.plant.step(U)
        self.a_prev2 = self.u_prev[Input.a]
        self.u_prev = U
        return info
