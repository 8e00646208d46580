"""Whose collision it was, in a replay (docs/replay.md, Collisions): a recorded vehicle placed from the log
cannot react, so a collision it drives into the ego is not the ego's.

Each collision's onset (the first step the ego's footprint overlaps a vehicle it did not overlap the step
before, the rectangles of :func:`controller.loop.sumo_env.rectangles_overlap`) is attributed by one
geometric rule: it is the log's (``collisions_by_log``) when the other vehicle is placed from the log
at that step, its front bumper is behind the ego's (it came from behind or from the side, the ego ahead)
and the ego has kept one lane over the last ``lane_window_s`` (it did not change lanes into it);
otherwise it is the ego's (``collisions_by_ego``: the ego ran into a vehicle ahead, changed lanes into
one, or hit a vehicle SUMO drives). The ``human`` policy is the log itself: collisions there are the
recording's (overlapping boxes of the recording).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.sumo_env import rectangles_overlap


class CollisionAttribution(EpisodeHook):
    """Counts the ego's collisions by whose they were (module docstring)."""

    def __init__(self, ego_length: float, ego_width: float, lane_window_s: float, dt: float) -> None:
        self.ego_length, self.ego_width = ego_length, ego_width
        self.lanes: deque[int] = deque(maxlen=max(1, int(round(lane_window_s / dt))) + 1)
        self.touching: set[str] = set()
        self.by_ego = self.by_log = 0

    def step(self, env, view: StepView) -> None:
        self.lanes.append(view.lane)
        obs = view.obs
        overlap = rectangles_overlap(
            view.x, view.y, self.ego_length, self.ego_width, obs.lon, obs.lat, obs.length, view.widths
        )
        now = {str(obs.ids[i]) for i in np.flatnonzero(overlap)}
        kept_lane = len(set(self.lanes)) == 1
        for i in np.flatnonzero(overlap):
            vid = str(obs.ids[i])
            if vid in self.touching:
                continue
            logs = (
                bool(getattr(env, "log_driven", lambda _: False)(vid)) and obs.lon[i] < view.x and kept_lane
            )
            self.by_log += int(logs)
            self.by_ego += int(not logs)
        self.touching = now

    def summary(self) -> dict:
        return {"collisions_by_ego": self.by_ego, "collisions_by_log": self.by_log}
