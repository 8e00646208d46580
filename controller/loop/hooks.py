"""The observers of a closed-loop episode: what :class:`controller.loop.episode.Episode` hands them.

Every piece of an episode's bookkeeping is an :class:`EpisodeHook`: the trace and its safety figures
(:mod:`controller.loop.trace`), the predictor's in-loop accuracy (:mod:`controller.loop.scoring`), the
perceived tracks of ``dataset_out`` (:mod:`controller.loop.recording`), the lane-change clips
(:mod:`controller.loop.clips`) and the sumo-gui drawing (:mod:`controller.loop.gui`). A hook sees the
episode; it changes nothing the controller sees, and what it does is outside the timed step. A new
metric is a new hook or a method on one (docs/extending.md, Stepping an episode, and observing it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from controller.loop.driver import StepInfo
from controller.loop.perception import LaneNeighbours, Observation, Perception

if TYPE_CHECKING:
    from controller.loop.driver import MPCDriver
    from controller.loop.sumo_env import SumoEpisode


@dataclass(kw_only=True)
class StepView:
    """One step as the loop saw it: the ego's state, what was around it, and what the controller made
    of it (``driver`` None under the ``sumo`` policy)."""

    k: int  # step since the policy took over
    t: float  # s since the policy took over
    policy: str
    x: float  # m, the ego's front bumper, longitudinal
    y: float  # m, lateral
    yaw: float  # rad
    speed: float  # m/s
    accel: float  # m/s^2, the acceleration applied over the step (the NMPC's input, or SUMO's)
    lane: int  # the ego's lane (datagen.road.Road.lane_of)
    obs: Observation  # the vehicles around the ego (SUMO's context subscription)
    widths: np.ndarray  # m, of the vehicles in ``obs``
    perception: Perception
    nbrs: LaneNeighbours
    info: StepInfo
    driver: MPCDriver | None
    step_ms: float  # ms of the timed step: perception, prediction, decision and control
    sumo_collision: bool = False  # SUMO reported the ego in a collision at its step (set after it)

    def sumo_ids(self) -> dict[int, str]:
        """``{perception id: SUMO id}`` of the vehicles in ``obs`` (the predictions are keyed by the former)."""
        return {self.perception.vid(str(s)): str(s) for s in self.obs.ids}


class EpisodeHook:
    """An observer of one policy's episode; every method is optional (subclass and override)."""

    def start(self, env: SumoEpisode, policy: str) -> None:
        """The policy has just taken the ego over (the ego is in SUMO)."""

    def perceived(self, env: SumoEpisode, perception: Perception) -> None:
        """The perception has observed a frame (the warm-up's history frames included), at SUMO's step
        ``env.step_index``."""

    def step(self, env: SumoEpisode, view: StepView) -> None:
        """Step ``view.k`` is decided and the ego placed; the scenario's events and SUMO step next."""

    def stepped(self, env: SumoEpisode, view: StepView) -> None:
        """SUMO has stepped (``view.sumo_collision`` is set)."""

    def summary(self) -> dict:
        """The hook's figures of the episode (merged into its summary where the caller asks)."""
        return {}
