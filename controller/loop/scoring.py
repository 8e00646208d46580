"""The predictor's accuracy inside the loop (docs/evaluation.md, In-loop prediction accuracy).

:class:`PredictionScore` scores every predicted target's position ``h`` frames ahead against where the
perception sees it ``h`` frames later; :class:`PredictionScoring` is the episode hook that scores the
policy's predictor and its frozen-time baseline on the very same scenes.
"""

from __future__ import annotations

import math

import numpy as np

from controller.loop.hooks import EpisodeHook, StepView
from controller.loop.sumo_env import SumoEpisode


class PredictionScore:
    """The predictor's accuracy inside the loop: every predicted target's position ``h`` frames ahead
    against where perception sees it ``h`` frames later (targets that left the perception are skipped),
    per horizon, as a whole and per axis (longitudinal: the decision's and the NMPC's leader and follower
    positions; lateral: where a predicted lane change lands)."""

    def __init__(self, horizons_frames: tuple[int, ...], dt: float) -> None:
        self.horizons = tuple(int(h) for h in horizons_frames)
        self.dt = dt
        self.pending: dict[int, list] = {}
        self.sq: dict[int, list[tuple[float, float]]] = {h: [] for h in self.horizons}

    def add(self, frame: int, predictions: dict[int, np.ndarray]) -> None:
        for vid, traj in predictions.items():
            for h in self.horizons:
                if h <= len(traj):
                    self.pending.setdefault(frame + h, []).append((vid, h, traj[h - 1]))

    def resolve(self, frame: int, positions: dict[int, np.ndarray]) -> None:
        for vid, h, p in self.pending.pop(frame, []):
            if vid in positions:
                d = p - positions[vid]  # [lateral, longitudinal]
                self.sq[h].append((float(d[1] ** 2), float(d[0] ** 2)))

    def summary(self) -> dict:
        """``prediction_rmse_{h}s_m`` (Euclidean), ``prediction_rmse_lon_{h}s_m``,
        ``prediction_rmse_lat_{h}s_m`` and ``prediction_samples_{h}s`` per horizon."""
        out = {}
        for h in self.horizons:
            tag = f"{h * self.dt:g}s"
            sq = np.array(self.sq[h], dtype=float).reshape(-1, 2)
            n = len(sq)
            lon, lat = (float(np.sqrt(np.mean(sq[:, i]))) if n else math.nan for i in (0, 1))
            out[f"prediction_rmse_{tag}_m"] = float(np.sqrt(np.mean(sq.sum(1)))) if n else math.nan
            out[f"prediction_rmse_lon_{tag}_m"] = lon
            out[f"prediction_rmse_lat_{tag}_m"] = lat
            out[f"prediction_samples_{tag}"] = n
        return out


class PredictionScoring(EpisodeHook):
    """Scores the MPC driver's predictor (``prediction_*`` keys) and its baseline, frozen time on the
    same targets (``baseline_prediction_*``), every step; nothing under the ``sumo`` policy."""

    def __init__(self, horizons_frames: tuple[int, ...], dt: float) -> None:
        self.policy = PredictionScore(horizons_frames, dt)
        self.baseline = PredictionScore(horizons_frames, dt)

    def step(self, env: SumoEpisode, view: StepView) -> None:
        if view.driver is None:
            return
        seen = view.perception.current_positions()
        self.policy.resolve(view.k, seen)
        self.policy.add(view.k, view.driver.last_predictions)
        self.baseline.resolve(view.k, seen)
        self.baseline.add(view.k, view.driver.last_baseline)

    def summary(self) -> dict:
        baseline = {
            k.replace("prediction_", "baseline_prediction_"): v for k, v in self.baseline.summary().items()
        }
        return self.policy.summary() | baseline


def score_samples_key(rmse_key: str) -> str:
    """The sample count's key of a :class:`PredictionScore` RMSE key (e.g. ``prediction_rmse_lon_1s_m`` ->
    ``prediction_samples_1s``; ``baseline_`` prefixes are kept)."""
    key = rmse_key.removesuffix("_m").replace("prediction_rmse_", "prediction_samples_")
    return key.replace("_lon_", "_").replace("_lat_", "_")
