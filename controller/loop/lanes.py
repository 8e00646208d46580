"""Predicted lane occupancy over the horizon: per candidate lane and step, the leader and the follower.

The predictors forecast every perceived vehicle that could be in the ego's, the left or the right lane
within the horizon (:func:`candidates`). Each forecast is one or more trajectories (:class:`Forecast`:
the most likely maneuver, the probability-weighted mean of the modes, or every mode with probability
``>= p_min``; ``use`` of :class:`PredictionParams`), each with a longitudinal and lateral margin per
step (``margin``: none, the predictor's validation RMSE, the CS-LSTM's own Gaussian spread, or the
equal-risk margins that the real vehicle passes with probability ``risk`` per step and tail,
:mod:`cslstm.margins`).
:func:`lane_envelopes` turns them into, per lane and step ``k = 0..T``:

- the **leader envelope**: among the vehicles whose front is ahead of the ego's front now, the nearest
  predicted rear bumper, moved back by ``kappa`` x the longitudinal margin, of the trajectories whose
  predicted footprint (lateral position +- half the vehicle's width +- ``kappa`` x the lateral margin)
  overlaps the lane at step k;
- the **follower envelope**: likewise among the vehicles behind, the farthest predicted front bumper,
  moved forward by ``kappa`` x the margin, with that trajectory's own predicted speed;

NaN where no such vehicle is. A vehicle predicted to cut into the ego's lane thus becomes its leader
from the step its footprint is predicted to reach the lane. Whether a vehicle is ahead or behind is
fixed by now (the ego's own future is what the MPC decides). ``occupancy=current`` is the paper's
reading (docs/prediction.md): each vehicle stays in the lane it is in now, as a point, over the whole
horizon; the envelope of the ego's lane is then today's leader's prediction exactly.

Branches (``control.branches=contingency``, :func:`branch_envelopes`): from the same forecasts, the
**nominal** envelopes (every vehicle at its most likely mode) and the **contingency** envelopes (every
credible mode: :func:`lane_envelopes` on all the paths, the ``modes`` envelope), with the probability
``p_c`` of the contingency (:meth:`BranchEnvelopes.p_c`): the probability that at least one vehicle whose
credible non-nominal modes make the contingency envelope differ from the nominal one follows one of them,
``p_c = 1 - prod_v (1 - q_v)`` over those vehicles ``v``, ``q_v`` the summed probability of its credible
non-nominal modes (the vehicles taken as independent; the modes below ``p_min`` are in neither branch).
With one mode per vehicle (frozen time, ``use`` other than ``modes``) both branches coincide and
``p_c = 0``.

These sequences feed the decision's per-lane LP (:class:`controller.mpc.decision.LaneScene`, NaN where
no vehicle is) and the NMPC's leader and rear-gap hinges (:mod:`controller.mpc.control`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from datagen.road import Road

USES = ("most_likely", "weighted", "modes")
MARGINS = ("none", "rmse", "sigma", "risk")
OCCUPANCIES = ("predicted", "current")


@dataclass(frozen=True)
class PredictionParams:
    """How the predictions reach the MPC (conf/prediction/*.yaml), the same for every predictor."""

    use: str  # most_likely (the paper's) | weighted (probability-weighted mean of the modes) | modes
    p_min: float  # with use=modes: a maneuver mode with at least this probability is its own trajectory
    margin: str  # none | rmse (validation RMSE per step) | sigma (the CS-LSTM's spread) | risk (equal-risk)
    risk: float  # with margin=risk: the one-sided probability per step that the real vehicle passes the margin
    kappa: float  # margins in units of the margin: a leader moved back by kappa x margin, a follower forward
    occupancy: str  # predicted (footprints per step) | current (the paper's: the current lane, as a point)
    lane_reach: int  # lanes: a vehicle at most this many lanes from the ego's is predicted
    default_width: float  # m: a vehicle's width where the perception gives none

    def __post_init__(self) -> None:
        if self.use not in USES:
            raise ValueError(f"prediction.use '{self.use}' unknown: use one of {list(USES)}")
        if self.margin not in MARGINS:
            raise ValueError(f"prediction.margin '{self.margin}' unknown: use one of {list(MARGINS)}")
        if self.occupancy not in OCCUPANCIES:
            raise ValueError(
                f"prediction.occupancy '{self.occupancy}' unknown: use one of {list(OCCUPANCIES)}"
            )
        if not 0.0 < self.risk < 0.5:
            raise ValueError(f"prediction.risk must lie in (0, 0.5), got {self.risk}: e.g. prediction.risk=0.05")
        if not 0.0 <= self.p_min <= 1.0:
            raise ValueError(f"prediction.p_min must lie in [0, 1], got {self.p_min}")
        if self.kappa < 0 or self.lane_reach < 0 or self.default_width <= 0:
            raise ValueError(
                f"prediction: need kappa >= 0, lane_reach >= 0 and default_width > 0, got {self.kappa}, "
                f"{self.lane_reach}, {self.default_width}"
            )


@dataclass
class Forecast:
    """One vehicle's predicted trajectories over ``k = 0..T`` (row 0 = now).

    ``paths (M, T + 1, 2)`` ``[lateral, longitudinal front bumper]``; ``margin (M, T + 1, 2)`` the
    one-sigma-like margin per path and step ``[lateral, longitudinal]`` (zeros: none); ``length``,
    ``width`` of the vehicle (m)."""

    vid: int
    paths: np.ndarray
    margin: np.ndarray
    length: float
    width: float


@dataclass
class LaneEnvelope:
    """One lane's predicted leader and follower over ``k = 0..T``, NaN (ids -1) where none.

    ``leader_rear``: the leader's rear bumper (its front minus its length), moved back by the margin;
    ``follower_front``: the follower's front bumper, moved forward by the margin; ``follower_speed``:
    that trajectory's predicted speed (m/s)."""

    lane: int
    leader_rear: np.ndarray
    leader_id: np.ndarray
    follower_front: np.ndarray
    follower_speed: np.ndarray
    follower_id: np.ndarray

    @property
    def has_leader(self) -> bool:
        return bool(np.any(np.isfinite(self.leader_rear)))

    @property
    def has_follower(self) -> bool:
        return bool(np.any(np.isfinite(self.follower_front)))


def candidates(ego_lane: int, lanes: np.ndarray, reach: int) -> np.ndarray:
    """Indices of the vehicles whose current lane is at most ``reach`` lanes from the ego's (``reach = 2``:
    a vehicle two lanes over can still move into a neighbour lane within the horizon)."""
    return np.flatnonzero(np.abs(np.asarray(lanes, dtype=int) - int(ego_lane)) <= int(reach))


def mode_paths(
    modes: np.ndarray, probs: np.ndarray, spread: np.ndarray | None, use: str, p_min: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """The trajectories one vehicle enters the envelope with, from its maneuver modes ``modes (K, n, 2)``
    with probabilities ``probs (K,)`` and Gaussian spreads ``spread (K, n, 2)`` (or None):

    - ``most_likely``: the most probable mode and its spread;
    - ``weighted``: the probability-weighted mean, with the mixture's standard deviation per axis
      ``sqrt(sum_m p_m (sigma_m^2 + (mu_m - mu)^2))`` (without spreads: the modes' scatter alone);
    - ``modes``: every mode with ``p >= p_min`` (the most likely one always), each with its own spread.
    """
    probs = np.asarray(probs, dtype=float)
    best = int(np.argmax(probs))
    if use == "most_likely" or len(probs) == 1:
        return modes[best : best + 1], None if spread is None else spread[best : best + 1]
    if use == "weighted":
        w = probs / probs.sum()
        mean = np.einsum("k,knd->nd", w, modes)
        var = np.einsum("k,knd->nd", w, (modes - mean) ** 2)
        if spread is not None:
            var = var + np.einsum("k,knd->nd", w, spread**2)
        return mean[None], np.sqrt(var)[None]
    if use == "modes":
        keep = probs >= p_min
        keep[best] = True
        return modes[keep], None if spread is None else spread[keep]
    raise ValueError(f"unknown use '{use}': use one of {list(USES)}")


def mode_weights(probs: np.ndarray, use: str, p_min: float) -> np.ndarray:
    """The probabilities of the trajectories :func:`mode_paths` returns for the same arguments, in the
    same order: ``modes``: the kept modes' own; ``most_likely`` and ``weighted``: one trajectory, 1."""
    probs = np.asarray(probs, dtype=float)
    if use != "modes" or len(probs) == 1:
        return np.ones(1)
    keep = probs >= p_min
    keep[int(np.argmax(probs))] = True
    return probs[keep]


@dataclass
class BranchEnvelopes:
    """The two branches' lane envelopes from the same forecasts (module docstring, Branches).

    ``nominal``: every vehicle at its most likely trajectory; ``contingency``: every credible trajectory
    (the ``modes`` envelope); ``q``: per vehicle id, the summed probability of its credible trajectories
    other than the most likely one (0 for a vehicle with one)."""

    nominal: dict[int, LaneEnvelope]
    contingency: dict[int, LaneEnvelope]
    q: dict[int, float]

    def differing(self, leader_lanes: Iterable[int], follower_lanes: Iterable[int] = ()) -> set[int]:
        """The vehicles whose credible non-nominal modes make the contingency's leader envelope of
        ``leader_lanes`` or follower envelope of ``follower_lanes`` differ from the nominal one: the
        contingency's leader (follower) at the steps where they differ."""
        out: set[int] = set()
        pairs = [(ln, "leader_rear", "leader_id") for ln in leader_lanes]
        pairs += [(ln, "follower_front", "follower_id") for ln in follower_lanes]
        for lane, pos, vid in pairs:
            if lane not in self.contingency:
                continue
            a, b = getattr(self.nominal[lane], pos), getattr(self.contingency[lane], pos)
            differ = ~((a == b) | (np.isnan(a) & np.isnan(b)))
            out.update(int(v) for v in getattr(self.contingency[lane], vid)[differ] if v >= 0)
        return out

    def p_c(self, leader_lanes: Iterable[int], follower_lanes: Iterable[int] = ()) -> float:
        """The contingency's probability for what those envelopes hold: ``1 - prod (1 - q_v)`` over
        :meth:`differing` (0 where the envelopes coincide)."""
        vids = self.differing(leader_lanes, follower_lanes)
        return float(1.0 - np.prod([1.0 - self.q.get(v, 0.0) for v in vids]))


def branch_envelopes(
    forecasts: list[Forecast],
    weights: list[np.ndarray],
    ego_lon: float,
    lanes: list[int],
    road: Road,
    kappa: float,
    dt: float,
    steps: int,
    occupancy: str = "predicted",
) -> BranchEnvelopes:
    """The nominal and the contingency envelopes of ``lanes`` (:class:`BranchEnvelopes`) from the same
    forecasts; ``weights[i]``: the probabilities of ``forecasts[i]``'s paths (:func:`mode_weights`); the
    other arguments as :func:`lane_envelopes`'."""
    nominal, q = [], {}
    for f, w in zip(forecasts, weights, strict=True):
        best = int(np.argmax(w))
        nominal.append(
            Forecast(f.vid, f.paths[best : best + 1], f.margin[best : best + 1], f.length, f.width)
        )
        q[f.vid] = float(np.sum(w) - w[best])
    args = (ego_lon, lanes, road, kappa, dt, steps, occupancy)
    return BranchEnvelopes(lane_envelopes(nominal, *args), lane_envelopes(forecasts, *args), q)


def lane_envelopes(
    forecasts: list[Forecast],
    ego_lon: float,
    lanes: list[int],
    road: Road,
    kappa: float,
    dt: float,
    steps: int,
    occupancy: str = "predicted",
) -> dict[int, LaneEnvelope]:
    """Per lane of ``lanes``, the leader and follower envelopes over ``k = 0..steps - 1`` (module
    docstring; every forecast has ``steps`` rows). ``ego_lon``: the ego's front bumper now; ``dt``: s
    between steps (for the followers' speeds)."""
    n = int(steps)
    out: dict[int, LaneEnvelope] = {}
    lat = [f.paths[..., 0] for f in forecasts]
    lon = [f.paths[..., 1] for f in forecasts]
    for lane in lanes:
        lo, hi = road.lane_bounds(lane)
        lead = np.full(n, np.nan)
        lead_id = np.full(n, -1, dtype=np.int64)
        foll = np.full(n, np.nan)
        foll_v = np.full(n, np.nan)
        foll_id = np.full(n, -1, dtype=np.int64)
        for i, f in enumerate(forecasts):
            if occupancy == "current":
                here = int(road.lane_of(lat[i][0, 0])) == lane
                inside = np.full(lat[i].shape, here)
            else:
                half = f.width / 2.0 + kappa * f.margin[..., 0]
                # (M, n): the footprint overlaps the lane
                inside = (lat[i] + half > lo) & (lat[i] - half < hi)
            if not inside.any():
                continue
            if f.paths[0, 0, 1] > ego_lon:  # ahead now: a leader candidate
                rear = np.where(inside, lon[i] - f.length - kappa * f.margin[..., 1], np.inf).min(axis=0)
                better = rear < np.where(np.isnan(lead), np.inf, lead)
                lead = np.where(better, rear, lead)
                lead_id = np.where(better, f.vid, lead_id)
            else:
                front = np.where(inside, lon[i] + kappa * f.margin[..., 1], -np.inf)
                m = np.argmax(front, axis=0)
                best = front[m, np.arange(n)]
                speed = np.gradient(lon[i], dt, axis=1) if n > 1 else np.zeros_like(lon[i])
                better = best > np.where(np.isnan(foll), -np.inf, foll)
                foll = np.where(better, best, foll)
                foll_v = np.where(better, speed[m, np.arange(n)], foll_v)
                foll_id = np.where(better, f.vid, foll_id)
        out[lane] = LaneEnvelope(lane, lead, lead_id, foll, foll_v, foll_id)
    return out
