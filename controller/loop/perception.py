"""Closed-loop perception: what the ego knows of its surroundings each 0.1 s step (docs/evaluation.md).

Every vehicle within ``perception_range`` of the ego, with its last ``history_frames`` + 1 positions in
the recorder's coordinates (lateral y, longitudinal x of the front bumper), and per lane (left, own,
right) the leader and the follower with bumper-to-bumper gaps. Lanes come from
:meth:`datagen.road.Road.lane_of`, exactly as the recorder assigns them. Pure bookkeeping: SUMO feeds
it observations (:meth:`Perception.observe`), nothing here talks to SUMO.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from controller.loop.scene import PerceivedScene
from datagen.road import LEFT, Road


@dataclass(frozen=True)
class PerceptionParams:
    """conf/evaluate.yaml ``perception``."""

    perception_range: float  # m: every vehicle this close to the ego is perceived (covers the social grid)
    history_frames: int  # frames before now: the predictor's history (paper, Future State Prediction)
    track_range: float  # m: vehicles are tracked this far out so that they have history on entering
    include_ego: bool  # the predictors' scene holds the ego (a neighbour of the vehicles around it)


@dataclass(frozen=True)
class Neighbour:
    """A leader or follower of the ego in one lane."""

    vid: int
    pos: float  # longitudinal position of the front bumper (m)
    lat: float
    speed: float
    length: float
    gap: float  # bumper to bumper (m); negative when overlapping


@dataclass
class LaneNeighbours:
    """Leader and follower of each lane offset (+1 left, 0 own, -1 right) that exists on the road."""

    lanes: dict[int, int] = field(default_factory=dict)  # offset -> lane index
    leaders: dict[int, Neighbour | None] = field(default_factory=dict)
    followers: dict[int, Neighbour | None] = field(default_factory=dict)


@dataclass
class Observation:
    """The raw state of the vehicles near the ego at one step (from SUMO's context subscription)."""

    ids: list[str]
    lat: np.ndarray
    lon: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray | None = None  # m, where the source gives it (the lane envelopes' footprints)


class Perception:
    """Rolling histories of the vehicles around the ego and the per-lane neighbour lists."""

    def __init__(self, params: PerceptionParams, road: Road, ego_length: float) -> None:
        self.params = params
        self.road = road
        self.ego_length = ego_length
        self._ids: dict[str, int] = {}
        self._hist: dict[int, deque] = {}
        self._members = None
        self.frame = -1

    def vid(self, sumo_id: str) -> int:
        """Stable integer id (> 0) of a SUMO vehicle, as the grids and predictors use them."""
        return self._ids.setdefault(sumo_id, len(self._ids) + 1)

    def observe(self, frame: int, ego_id: str, ego_lat: float, ego_lon: float, others: Observation) -> None:
        """Record this frame's positions of the ego and of the vehicles around it."""
        self.frame = frame
        n = self.params.history_frames + 1
        keep = np.abs(others.lon - ego_lon) <= self.params.track_range
        seen = {self.vid(ego_id)}
        self._push(self.vid(ego_id), frame, ego_lat, ego_lon, n)
        for sid, y, x in zip(np.asarray(others.ids)[keep], others.lat[keep], others.lon[keep], strict=True):
            v = self.vid(str(sid))
            seen.add(v)
            self._push(v, frame, float(y), float(x), n)
        for v in [v for v in self._hist if v not in seen]:
            del self._hist[v]
        self._last = others
        self._ego = (self.vid(ego_id), ego_lat, ego_lon)
        self._members = None  # scene_members() of this frame, computed once on first use

    def _push(self, v: int, frame: int, lat: float, lon: float, n: int) -> None:
        h = self._hist.get(v)
        if h is None:
            h = self._hist[v] = deque(maxlen=n)
        elif h and h[-1][0] != frame - 1:
            h.clear()  # a gap in observation: start the track anew
        h.append((frame, lat, lon))

    def history(self, vids: list[int]) -> np.ndarray:
        """(n, history_frames + 1, 2) positions [lateral, longitudinal], oldest first; NaN where unseen."""
        n = self.params.history_frames + 1
        out = np.full((len(vids), n, 2), np.nan)
        for i, v in enumerate(vids):
            h = self._hist.get(v)
            if not h:
                continue
            arr = np.array([(lat, lon) for (_, lat, lon) in h])
            out[i, n - len(arr) :] = arr
        return out

    def current_positions(self) -> dict[int, np.ndarray]:
        """``{vid: [lateral, longitudinal]}`` of every tracked vehicle observed this frame."""
        return {v: np.array(h[-1][1:]) for v, h in self._hist.items() if h and h[-1][0] == self.frame}

    def scene_members(self) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Vehicles within the perception range (the ego first): ids, lanes, lat, lon, speed, length.
        Computed once per frame (the neighbours, the predictors' scene and the loop's bookkeeping all
        read it); treat the arrays as read-only."""
        if self._members is None:
            self._members = self._scene_members()
        return self._members

    def _scene_members(self):
        o = self._last
        ego_vid, ego_lat, ego_lon = self._ego
        near = np.abs(o.lon - ego_lon) <= self.params.perception_range
        ids = [ego_vid] + [self.vid(str(s)) for s in np.asarray(o.ids)[near]]
        lat = np.r_[ego_lat, o.lat[near]]
        lon = np.r_[ego_lon, o.lon[near]]
        speed = np.r_[np.nan, o.speed[near]]
        length = np.r_[self.ego_length, o.length[near]]
        width = o.width[near] if o.width is not None else np.full(int(near.sum()), np.nan)
        self._widths = np.r_[np.nan, width]
        return ids, self.road.lane_of(lat), lat, lon, speed, length

    def member_widths(self) -> np.ndarray:
        """Widths (m) of the :meth:`scene_members` in their order (NaN: not given; the ego's is NaN)."""
        self.scene_members()
        return self._widths

    def scene(self) -> PerceivedScene:
        """The :class:`PerceivedScene` the predictors take: the ego first, unless ``include_ego`` is off
        (an ablation: the targets' social grids then lack the ego)."""
        ids, lanes, lat, lon, speed, length = self.scene_members()
        if not self.params.include_ego:
            ids, lanes, length = ids[1:], lanes[1:], length[1:]
        return PerceivedScene(np.array(ids), lanes, self.history(ids), length)

    def neighbours(self) -> LaneNeighbours:
        """Leader and follower in the left, own and right lane of the ego (those lanes that exist)."""
        ids, lanes, lat, lon, speed, length = self.scene_members()
        return lane_neighbours(
            self.road,
            lanes[0],
            lon[0],
            self.ego_length,
            ids[1:],
            lanes[1:],
            lat[1:],
            lon[1:],
            speed[1:],
            length[1:],
        )


def lane_neighbours(
    road: Road,
    ego_lane: int,
    ego_lon: float,
    ego_length: float,
    ids,
    lanes: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    speed: np.ndarray,
    length: np.ndarray,
) -> LaneNeighbours:
    """Per lane offset, the nearest vehicle whose front is ahead of the ego's front (leader) and the
    nearest whose front is behind it (follower); gaps bumper to bumper."""
    out = LaneNeighbours()
    for off in (LEFT, 0, -LEFT):
        lane = ego_lane + off
        if not road.has_lane(lane):
            continue
        out.lanes[off] = lane
        sel = np.flatnonzero(lanes == lane)
        ahead = sel[lon[sel] > ego_lon]
        behind = sel[lon[sel] <= ego_lon]
        out.leaders[off] = None
        out.followers[off] = None
        if len(ahead):
            i = ahead[np.argmin(lon[ahead])]
            out.leaders[off] = Neighbour(
                int(ids[i]),
                float(lon[i]),
                float(lat[i]),
                float(speed[i]),
                float(length[i]),
                gap=float(lon[i] - length[i] - ego_lon),
            )
        if len(behind):
            i = behind[np.argmax(lon[behind])]
            out.followers[off] = Neighbour(
                int(ids[i]),
                float(lon[i]),
                float(lat[i]),
                float(speed[i]),
                float(length[i]),
                gap=float(ego_lon - ego_length - lon[i]),
            )
    return out
