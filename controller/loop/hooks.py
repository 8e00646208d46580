"""What a closed-loop episode hands to its optional per-step hooks.

:func:`controller.loop.episode.run_episode` takes hooks (none by default): the sumo-gui drawing
(:mod:`controller.loop.gui`) and the recorder of the scenes around each lane change that the
evaluation's animation draws (:mod:`controller.loop.clips`). Each gets :meth:`EpisodeHook.start` once the
policy drives the ego and :meth:`EpisodeHook.step` every step, after the step's decision and before SUMO
steps; what they do is outside the timed step and changes nothing the controller sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from controller.loop.driver import StepInfo
from controller.loop.perception import LaneNeighbours, Observation, Perception

if TYPE_CHECKING:
    from controller.loop.driver import MPCDriver
    from controller.loop.sumo_env import SumoEpisode


@dataclass
class StepView:
    """One step as the loop saw it: the ego's state of the trace's row, what was around it, and what the
    controller made of it (``driver`` None under the ``sumo`` policy)."""

    k: int  # step since the policy took over
    t: float  # s since the policy took over
    policy: str
    x: float  # m, the ego's front bumper, longitudinal
    y: float  # m, lateral
    yaw: float  # rad
    speed: float  # m/s
    lane: int  # the ego's lane (datagen.road.Road.lane_of)
    obs: Observation  # the vehicles around the ego (SUMO's context subscription)
    widths: np.ndarray  # m, of the vehicles in ``obs``
    perception: Perception
    nbrs: LaneNeighbours
    info: StepInfo
    driver: MPCDriver | None

    def sumo_ids(self) -> dict[int, str]:
        """``{perception id: SUMO id}`` of the vehicles in ``obs`` (the predictions are keyed by the former)."""
        return {self.perception.vid(str(s)): str(s) for s in self.obs.ids}


class EpisodeHook(Protocol):
    """An observer of one policy's episode."""

    def start(self, env: SumoEpisode, policy: str) -> None:
        """The policy has just taken the ego over (the ego is in SUMO)."""

    def step(self, env: SumoEpisode, view: StepView) -> None:
        """Step ``view.k`` is decided; SUMO steps next."""
