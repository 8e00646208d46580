"""What the ego's braking and the MPC's envelopes were worth against the real traffic (docs/evaluation.md,
Metrics): phantom brakes and the in-loop exceedance of the lane envelopes.

Both are judged after the episode against the vehicles' recorded ground truth, SUMO's positions of
every vehicle around the ego at every step (:class:`TruthLog`), not against any prediction:

- :class:`PhantomBrakes` (``phantom_brakes``): spells of steps at which the ego commands an acceleration
  of at most ``-phantom_brake_mps2`` while no real vehicle in its lane (ahead of it) or in its target
  lane (ahead, beside or behind) comes within the hard gap ``2b`` of it in the next
  ``phantom_horizon_s``, the vehicles at their recorded motion and the ego going on at its speed of that
  step (:func:`phantom_steps`);
- :class:`EnvelopeExceedance` (``envelope_exceedance_{h}s``): how often a real leader (follower) of a
  lane came closer to the ego than the leader (follower) envelope the MPC used for that lane and step
  ``h`` frames earlier (:func:`exceeds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.sumo_env import SumoEpisode
from controller.mpc.vehicle import Input
from datagen.road import Road


@dataclass
class Truth:
    """The real vehicles around the ego at one step (SUMO's context subscription, the ego excluded):
    SUMO ids, lateral position and front bumper (m), length and width (m; NaN width: a point)."""

    ids: list[str]
    lat: np.ndarray
    lon: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def in_lane(self, road: Road, lane: int) -> np.ndarray:
        """Boolean per vehicle: its footprint (lateral position +- half its width) overlaps ``lane``."""
        lo, hi = road.lane_bounds(lane)
        half = np.nan_to_num(self.width, nan=0.0) / 2.0
        return (self.lat + half > lo) & (self.lat - half < hi)


class TruthLog:
    """Every step's :class:`Truth`, by step index since the take-over."""

    def __init__(self) -> None:
        self.steps: list[Truth] = []

    def add(self, view: StepView) -> None:
        self.steps.append(self.of(view))

    @staticmethod
    def of(view: StepView) -> Truth:
        """The :class:`Truth` of one step."""
        obs = view.obs
        return Truth(
            [str(i) for i in obs.ids],
            np.asarray(obs.lat, float),
            np.asarray(obs.lon, float),
            np.asarray(obs.length, float),
            np.asarray(view.widths, float),
        )


# ----------------------------------------------------------------------------- phantom brakes


def phantom_steps(
    x: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    lane: np.ndarray,
    target_lane: np.ndarray,
    truth: list[Truth],
    road: Road,
    ego_length: float,
    min_gap: float,
    brake_mps2: float,
    horizon_steps: int,
    dt: float,
) -> np.ndarray:
    """Boolean per step: the ego commands ``accel <= -brake_mps2`` while no real vehicle comes within
    ``min_gap`` (m, bumper to bumper; negative: overlapping) of it over the steps ``k..k + horizon_steps``:
    in its lane ``lane[k]`` the vehicles whose front is ahead of the ego's front at ``k``, in its target
    lane ``target_lane[k]`` (where it differs) every vehicle; each at its recorded position ``truth[j]``
    and in the lane where its recorded footprint is at step ``j``, the ego at ``x[k] + speed[k] (j - k)
    dt`` (going on at its speed instead of braking). A step whose horizon runs past the recorded steps is
    not judged (False)."""
    n = len(x)
    out = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(np.asarray(accel, float) <= -brake_mps2):
        if k + horizon_steps >= n:
            continue
        ahead_ids = {i for i, lon in zip(truth[k].ids, truth[k].lon, strict=True) if lon > x[k]}
        lanes = {int(lane[k]), int(target_lane[k])}
        near = False
        for j in range(k, k + horizon_steps + 1):
            tr = truth[j]
            if not tr.ids:
                continue
            ego = x[k] + speed[k] * (j - k) * dt
            ahead = np.array([i in ahead_ids for i in tr.ids])
            rear_gap = tr.lon - tr.length - ego  # a vehicle ahead: its rear to the ego's front
            front_gap = ego - ego_length - tr.lon  # behind: the ego's rear to its front
            gap = np.where(ahead, rear_gap, front_gap)
            for ln in lanes:
                watched = tr.in_lane(road, ln) & (ahead | (ln != int(lane[k])))
                if np.any(watched & (gap < min_gap)):
                    near = True
                    break
            if near:
                break
        out[k] = not near
    return out


class PhantomBrakes(EpisodeHook):
    """``phantom_brakes`` of one episode (:func:`phantom_steps`, counted as spells): the ego's commanded
    acceleration each step (the MPC's input of that step; SUMO's acceleration under the ``sumo`` policy),
    its lane and target lane, and the ground truth around it."""

    def __init__(
        self,
        road: Road,
        dt: float,
        ego_length: float,
        min_gap: float,
        brake_mps2: float,
        horizon_s: float,
    ) -> None:
        self.road, self.dt, self.ego_length = road, dt, ego_length
        self.min_gap, self.brake_mps2 = min_gap, brake_mps2
        self.horizon_steps = int(round(horizon_s / dt))
        self.truth = TruthLog()
        self.rows: list[tuple[float, float, float, int, int]] = []

    def step(self, env: SumoEpisode, view: StepView) -> None:
        mpc = view.driver is not None
        accel = float(view.driver.u_prev[Input.a]) if mpc else view.accel
        target = view.info.target_lane if mpc else view.lane
        self.rows.append((view.x, view.speed, accel, view.lane, target))
        self.truth.add(view)

    def flags(self) -> np.ndarray:
        """Boolean per step: a phantom brake at that step."""
        if not self.rows:
            return np.zeros(0, dtype=bool)
        x, v, a, lane, target = (np.array(c) for c in zip(*self.rows, strict=True))
        return phantom_steps(
            x,
            v,
            a,
            lane,
            target,
            self.truth.steps,
            self.road,
            self.ego_length,
            self.min_gap,
            self.brake_mps2,
            self.horizon_steps,
            self.dt,
        )

    def summary(self) -> dict:
        flags = self.flags()
        return {"phantom_brakes": int(np.count_nonzero(flags & ~np.r_[False, flags[:-1]]))}


# ----------------------------------------------------------------------------- envelope exceedance


def exceeds(
    envelope: float, truth: Truth, candidates: set[str], road: Road, lane: int, leader: bool
) -> bool | None:
    """Whether the real leader (``leader``) or follower of ``lane`` among ``candidates`` (the SUMO ids of
    the vehicles ahead of, resp. behind, the ego when the envelope was made) came closer than the
    ``envelope`` (a rear bumper for a leader, a front bumper for a follower; NaN: the envelope had no
    vehicle, so any real one exceeds it): the nearest real rear bumper below it, the farthest real
    front bumper above it. None where no such real vehicle is in the lane (no sample)."""
    return exceeds_among(envelope, truth, truth.in_lane(road, lane) & known(truth, candidates), leader)


def known(truth: Truth, candidates: set[str]) -> np.ndarray:
    """Boolean per vehicle of ``truth``: its id is among ``candidates``."""
    return np.fromiter((i in candidates for i in truth.ids), dtype=bool, count=len(truth.ids))


def exceeds_among(envelope: float, truth: Truth, inside: np.ndarray, leader: bool) -> bool | None:
    """:func:`exceeds` with the vehicles of the lane among the candidates given (``inside``, boolean per
    vehicle of ``truth``)."""
    if not inside.any():
        return None
    if leader:
        real = float(np.min(truth.lon[inside] - truth.length[inside]))
        return bool(math.isnan(envelope) or real < envelope)
    real = float(np.max(truth.lon[inside]))
    return bool(math.isnan(envelope) or real > envelope)


class EnvelopeExceedance(EpisodeHook):
    """``envelope_exceedance_{h}s`` (fraction) and ``envelope_samples_{h}s`` per horizon ``h`` frames: at
    every MPC step, for every lane the driver made envelopes for (``MPCDriver.last_envelopes``) and for
    its leader and its follower side, whether the real vehicle of that lane and side ``h`` frames later
    came closer than that envelope's step ``h`` (:func:`exceeds`; the candidates are the vehicles the
    perception saw at the step, ahead or behind the ego's front bumper as the envelopes take them);
    sampled where such a real vehicle is there. Nothing under the ``sumo`` policy."""

    def __init__(self, road: Road, horizons_frames: tuple[int, ...], dt: float) -> None:
        self.road, self.dt = road, dt
        self.horizons = tuple(int(h) for h in horizons_frames)
        self.pending: dict[int, list[tuple[int, int, bool, float, set[str]]]] = {}
        self.counts = {h: [0, 0] for h in self.horizons}  # [exceedances, samples]

    def step(self, env: SumoEpisode, view: StepView) -> None:
        truth = TruthLog.of(view)
        # The due samples share a few lanes and candidate sets (one pair of sets per earlier step): each
        # lane's and each set's mask is computed once per step.
        lanes: dict[int, np.ndarray] = {}
        among: dict[int, np.ndarray] = {}
        for h, lane, leader, value, cands in self.pending.pop(view.k, []):
            if lane not in lanes:
                lanes[lane] = truth.in_lane(self.road, lane)
            if id(cands) not in among:
                among[id(cands)] = known(truth, cands)
            hit = exceeds_among(value, truth, lanes[lane] & among[id(cands)], leader)
            if hit is not None:
                self.counts[h][0] += hit
                self.counts[h][1] += 1
        if view.driver is None or not view.driver.last_envelopes:
            return
        sumo = view.sumo_ids()
        members, _, _, lon, _, _ = view.perception.scene_members()
        ids = [sumo.get(int(m)) for m in members[1:]]  # row 0: the ego
        ahead = {i for i, x in zip(ids, lon[1:], strict=True) if i is not None and x > lon[0]}
        behind = {i for i in ids if i is not None} - ahead
        for lane, e in view.driver.last_envelopes.items():
            for h in self.horizons:
                if h < len(e.leader_rear):
                    due = self.pending.setdefault(view.k + h, [])
                    due.append((h, lane, True, float(e.leader_rear[h]), ahead))
                    due.append((h, lane, False, float(e.follower_front[h]), behind))

    def summary(self) -> dict:
        out = {}
        for h in self.horizons:
            tag = f"{h * self.dt:g}s"
            hits, n = self.counts[h]
            out[f"envelope_exceedance_{tag}"] = hits / n if n else math.nan
            out[f"envelope_samples_{tag}"] = n
        return out
