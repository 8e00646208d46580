"""The closed loop's settings (conf/evaluate.yaml ``loop`` and ``reaction``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LoopParams:
    """conf/evaluate.yaml ``loop``."""

    settle_tol_y: float  # m: the ego "maintains a straight course" (paper) within this of y_ref
    min_gap: float  # m, 2b: gap violations are counted below this (paper, Constraints)
    cut_in_window_s: float  # s: a leader that entered the ego's lane this recently is a cut-in
    context_range: float  # m, SUMO context subscription around the ego
    score_horizons_frames: tuple  # frames ahead at which the predictor's in-loop error is scored
    hard_brake_mps2: float  # m/s^2: a deceleration beyond this is a hard brake (ego's and imposed)
    lane_change_rear_window_s: float  # s after each ego lane change in which the new follower is watched
    phantom_brake_mps2: float  # m/s^2 (> 0): a commanded deceleration of at least this is judged (phantom_brakes)
    phantom_horizon_s: float  # s: a braking is a phantom when no real vehicle comes within 2b this far ahead


@dataclass(frozen=True)
class ReactionParams:
    """conf/evaluate.yaml ``reaction``: when the ego starts reacting to a scripted event (docs/scenarios.md,
    Metrics)."""

    brake_mps2: float  # m/s^2 (< 0): a commanded acceleration below this is a reaction (braking)
    before_s: float  # s before the event's onset (or a cut-in's crossing) from which a reaction is looked for
    after_s: float  # s after it until which a reaction is looked for

    def __post_init__(self) -> None:
        if not self.brake_mps2 < 0 or not self.before_s >= 0 or not self.after_s > 0:
            raise ValueError(
                f"reaction: need brake_mps2 < 0, before_s >= 0 and after_s > 0, got {self.brake_mps2}, "
                f"{self.before_s}, {self.after_s}"
            )
