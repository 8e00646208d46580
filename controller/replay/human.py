"""The ``human`` policy of a replay: the taken-over vehicle drives as it was recorded, the reference row of
every replayed comparison. The episode and its hooks see it as they see an MPCDriver (``X``, ``u_prev``,
no predictions, no NMPC plan); each step its state is the log's at the next frame."""

from __future__ import annotations

import numpy as np

from controller.loop.driver import StepInfo
from controller.loop.perception import LaneNeighbours, Perception
from controller.mpc.vehicle import N_INPUT, N_STATE, Input, State
from controller.replay.log import FRAME_RATE_HZ, Track
from datagen.road import Road

HUMAN_POLICY = "human"


class LogDriver:
    """The recorded vehicle ``track`` from ``frame`` (the take-over) on."""

    def __init__(self, track: Track, frame: int, road: Road) -> None:
        self.track, self.frame, self.road = track, frame, road
        self.last_predictions: dict[int, np.ndarray] = {}
        self.last_baseline: dict[int, np.ndarray] = {}
        self.last_modes: dict = {}
        self.last_envelopes: dict = {}
        self.last_control = None
        self.X = np.zeros(N_STATE)
        self.u_prev = np.zeros(N_INPUT)

    def _state(self, frame: int) -> np.ndarray:
        X = np.zeros(N_STATE)
        X[State.x], X[State.y] = self.track.at(frame)
        X[State.phi] = self.track.yaw(frame)
        X[State.u] = self.track.speed(frame)
        return X

    def reset(self, X0: np.ndarray) -> None:
        """The log's state at the take-over (``X0``, SUMO's view of it, is the same placement)."""
        self.X = self._state(self.frame)
        self.u_prev = np.zeros(N_INPUT)

    def step(self, perception: Perception, nbrs: LaneNeighbours) -> StepInfo:
        """Advance to the next frame's logged state; the applied acceleration is the speed's change."""
        if self.frame + 1 > self.track.last:
            raise RuntimeError(f"the log of vehicle {self.track.vid} ends at frame {self.track.last}")
        self.frame += 1
        X = self._state(self.frame)
        self.u_prev = np.array([(X[State.u] - self.X[State.u]) * FRAME_RATE_HZ, 0.0])
        self.X = X
        lane = int(self.road.lane_of(X[State.y]))
        return StepInfo(target_lane=lane, delta=float(self.u_prev[Input.delta]))
