"""The paper's controller as one object that drives the ego each step: predict -> decide -> control -> plant.

:class:`MPCDriver` is built once per episode from a predictor, the lane-change decision (Algorithm 1),
the lane-change NMPC and the bicycle-model plant; :meth:`MPCDriver.step` takes the perception of one
0.1 s step and advances the plant's state, returning what it decided (:class:`StepInfo`).

Each step every perceived vehicle that could be in the ego's, the left or the right lane within the
horizon is predicted in one batched call, and the predictions become per-lane, per-step leader and
follower envelopes (:mod:`controller.loop.lanes`, settings ``prediction``: ``use``, ``margin``,
``kappa``, ``occupancy``). They feed the decision's LP per lane and the NMPC: its leader hinge on the
nearer of the current and target lanes' leaders at every step and, during a lane change, its rear-gap
hinge on the target lane's follower; a change whose predicted gap to that follower falls below
``rear_abort_gap`` before the ego has crossed the lane line is given up, back to the lane it left
(``StepInfo.aborted``; counted by the episode's ``lane_change_aborts``). The decision's ``u_d`` is not
applied: the inputs are the NMPC's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.loop.ego import EgoParams
from controller.loop.lanes import (
    Forecast,
    LaneEnvelope,
    PredictionParams,
    candidates,
    lane_envelopes,
    mode_paths,
)
from controller.loop.perception import LaneNeighbours, Perception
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
    decision_fallback_reason: str = ""  # why the decision fell back (decision.FALLBACK_REASONS), "" if not
    prediction_fallbacks: int = 0
    predictions: int = 0  # targets predicted this step (of which prediction_fallbacks got frozen time)
    delta: float = math.nan
    aborted: bool = False  # a lane change given up this step (the target lane's follower closing in)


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
        prediction: PredictionParams,
        baseline=None,
    ) -> None:
        """``baseline``: a second predictor run on the same targets for the record only (the loop scores
        it beside ``predictor``: frozen time on the very same scenes); it does not drive. Passing the
        predictor itself scores it twice without predicting twice. ``settle_tol_y``: decisions are taken
        only within this lateral distance (m) of the target lane's center. ``prediction``: how the
        predictions enter the lane envelopes (conf/prediction). A margin from the validation RMSE that
        the predictor's sidecar lacks is refused here, in one line."""
        self.predictor, self.decision, self.controller = predictor, decision, controller
        self.prediction = prediction
        if prediction.use != "most_likely":
            predictor.keep_modes = True  # the modes are decoded in the same call
        self._rmse = self._fallback_rmse = None
        if prediction.margin != "none":
            self._rmse, self._fallback_rmse = predictor.calibrated()
        self.last_envelopes: dict[int, LaneEnvelope] = {}
        """The lanes' predicted leader and follower envelopes of the last step (by lane index)."""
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
        self.lane_change_from: int | None = None  # the lane a change in progress left
        self.controller.reset()

    def _margin(self, fallback: bool, spread: np.ndarray | None) -> np.ndarray:
        """``(M, T, 2)`` or ``(T, 2)`` margin ``[lat, lon]`` at frames 1..T of one vehicle's paths."""
        p = self.prediction
        if p.margin == "none":
            return np.zeros((self.T, 2))
        rmse = self._fallback_rmse if fallback else self._rmse
        if p.margin == "sigma" and spread is not None and np.all(np.isfinite(spread)):
            return spread[..., : self.T, :]
        return rmse[: self.T]

    def _forecasts(self, result, now: np.ndarray, ids: list[int], lengths, widths) -> list[Forecast]:
        """Each predicted vehicle's trajectories (``prediction.use``) and margins over k = 0..T."""
        p, T = self.prediction, self.T
        out = []
        for i, vid in enumerate(ids):
            fb = bool(result.fallback_mask[i]) if len(result.fallback_mask) else False
            if p.use != "most_likely" and result.mode_positions is not None and not fb:
                paths, spread = mode_paths(
                    result.mode_positions[i, :, :T],
                    result.mode_probs[i],
                    result.mode_sigma[i, :, :T],
                    p.use,
                    p.p_min,
                )
            else:
                paths = result.positions[i : i + 1, :T]
                spread = None if result.sigma is None or fb else result.sigma[i : i + 1, :T]
            margin = np.broadcast_to(self._margin(fb, spread), paths.shape)
            m = len(paths)
            out.append(
                Forecast(
                    vid,
                    np.concatenate([np.broadcast_to(now[i], (m, 1, 2)), paths], axis=1),
                    np.concatenate([np.zeros((m, 1, 2)), margin], axis=1),
                    float(lengths[i]),
                    float(widths[i]) if np.isfinite(widths[i]) else p.default_width,
                )
            )
        return out

    @staticmethod
    def _series(a: np.ndarray) -> np.ndarray | None:
        """A per-step envelope, or None where no vehicle is at any step."""
        return a if np.any(np.isfinite(a)) else None

    def predict_lanes(
        self, perception: Perception, nbrs: LaneNeighbours, info: StepInfo
    ) -> dict[int, LaneEnvelope]:
        """Predict every perceived vehicle that could be in the ego's or a neighbour lane within the horizon
        (one batched call) and return the lanes' leader and follower envelopes over k = 0..T (by lane
        index, the lanes of ``nbrs``); ``info`` gets the prediction fallbacks."""
        p, T = self.prediction, self.T
        lane = int(self.road.lane_of(self.X[State.y]))
        members, lanes, lat, lon, _, lengths = perception.scene_members()
        sel = 1 + candidates(lane, lanes[1:], p.lane_reach)  # the ego (row 0) is no target
        ids = [int(members[i]) for i in sel]
        predictions: dict[int, np.ndarray] = {}
        self.last_predictions, self.last_baseline, self.last_modes = predictions, {}, {}
        forecasts: list[Forecast] = []
        if ids:
            scene = perception.scene()
            result = self.predictor.predict(scene, np.array(ids))
            info.prediction_fallbacks = int(result.fallbacks)
            info.predictions = len(ids)
            predictions = {v: result.positions[i] for i, v in enumerate(ids)}
            self.last_predictions = predictions
            if result.modes is not None:
                self.last_modes = {v: (result.modes[i], result.mode_probs[i]) for i, v in enumerate(ids)}
            if self.baseline is self.predictor:  # the policy's predictor is the baseline: no second call
                self.last_baseline = predictions
            elif self.baseline is not None:
                base = self.baseline.predict(scene, np.array(ids)).positions
                self.last_baseline = {v: base[i] for i, v in enumerate(ids)}
            now = np.c_[lat[sel], lon[sel]]
            forecasts = self._forecasts(result, now, ids, lengths[sel], perception.member_widths()[sel])
        env = lane_envelopes(
            forecasts,
            float(lon[0]),
            list(nbrs.lanes.values()),
            self.road,
            p.kappa,
            self.dt,
            T + 1,
            p.occupancy,
        )
        self.last_envelopes = env
        return env

    def lane_scenes(self, env: dict[int, LaneEnvelope], lane: int) -> dict[int, LaneScene]:
        """The decision's :class:`LaneScene` per lane from the envelopes (NaN: no vehicle at that step; the
        current lane's follower is not given, paper: "the following vehicle should be ignored")."""
        scenes = {}
        for ln, e in env.items():
            follower = self._series(e.follower_front) if ln != lane else None
            scenes[ln] = LaneScene(
                lane=ln,
                leader_pos=self._series(e.leader_rear),
                leader_length=0.0,  # the envelope holds rear bumpers
                follower_pos=follower,
                follower_speed=e.follower_speed if follower is not None else None,
                leader_id=e.leader_id,
                follower_id=e.follower_id if follower is not None else None,
            )
        return scenes

    def step(self, perception: Perception, nbrs: LaneNeighbours) -> StepInfo:
        info = StepInfo()
        lane = int(self.road.lane_of(self.X[State.y]))
        # 1.-2. Predict, and the lanes' predicted leaders and followers over k = 0..T.
        env = self.predict_lanes(perception, nbrs, info)
        # 3. Decide (Algorithm 1) only while driving straight in the target lane.
        settled = abs(self.X[State.y] - float(self.road.lane_center(self.target_lane))) < self.settle_tol_y
        if settled:
            self.lane_change_from = None
            l_sw = self.choose_lane(env, lane, info)
            if l_sw != 0:
                self.lane_change_from = lane
                self.target_lane = lane + l_sw
        # 4. Control towards the target lane's center, minding at each step the nearer of the current and
        #    target lanes' leaders and, during a change, the target lane's follower behind the rear gap.
        res = self._control(env, lane)
        cp = self.controller.params
        if (
            self.lane_change_from is not None
            and lane == self.lane_change_from  # not yet across the lane line
            and cp.rear_abort_gap is not None
            and not res.fallback
            and np.min(res.rear_gap) < cp.rear_abort_gap
        ):
            self.target_lane, self.lane_change_from = self.lane_change_from, None
            info.aborted = True
            res = self._control(env, lane)
        info.target_lane = self.target_lane
        self.last_control = res
        info.control_fallback = res.fallback
        info.delta = res.delta
        # 5. The plant.
        U = np.array([res.a, res.delta])
        self.plant.step(U)
        self.a_prev2 = self.u_prev[Input.a]
        self.u_prev = U
        return info

    def choose_lane(self, env: dict[int, LaneEnvelope], lane: int, info: StepInfo) -> int:
        """Step 3: ``l_sw`` (-1 right, 0 keep, +1 left) of the decision (Algorithm 1) on the lanes'
        envelopes; ``info`` gets its choice, costs and fallback. The seam where another chooser (the Gym
        environment's actions, :mod:`controller.gym_env`) takes the decision's place."""
        scenes = self.lane_scenes(env, lane)
        a_now = self.u_prev[Input.a]
        ego_long = EgoLongState(s=self.X[State.x], v=self.X[State.u], a=a_now, j=(a_now - self.a_prev2) / self.dt)
        d = self.decision.decide(ego_long, lane, scenes)
        info.l_sw, info.costs, info.decision_fallback = d.l_sw, d.costs, d.fallback
        info.decision_fallback_reason = d.fallback_reason
        return d.l_sw

    def _control(self, env: dict[int, LaneEnvelope], lane: int) -> ControlResult:
        """One NMPC solve towards the target lane with the envelopes' leader and (during a change) follower."""
        rears = [env[ln].leader_rear for ln in {lane, self.target_lane} if ln in env]
        lead = np.fmin.reduce(rears) if rears else np.full(self.T + 1, np.nan)
        foll = speed = None
        if self.lane_change_from is not None and self.target_lane in env:
            e = env[self.target_lane]
            foll = self._series(e.follower_front)
            speed = e.follower_speed if foll is not None else None
        return self.controller.solve(
            self.X,
            float(self.road.lane_center(self.target_lane)),
            leader_pos=self._series(lead),
            leader_length=0.0,  # the envelope holds rear bumpers
            u_prev=self.u_prev,
            follower_pos=foll,
            follower_speed=speed,
        )
