"""How often the predictor fell back to frozen time over an episode, and the share beyond which the
episode fails.

The CS-LSTM gives a target frozen time instead when it was observed for fewer than the sidecar's
``min_history`` frames or its prediction is not finite (:class:`controller.loop.predictors.CSLSTMPredictor`);
a few per step are normal (vehicles entering the perception range), but a checkpoint the loop cannot
feed turns every prediction into one, and the run would compare frozen time with itself under the
CS-LSTM's name. :class:`FallbackWatch` is an episode observer (:class:`controller.loop.hooks.EpisodeHook`)
that counts them; :meth:`FallbackWatch.check` raises :class:`PredictionFallbackError` (one line) when the
share is above :attr:`FallbackLimit.max_share` (conf/evaluate.yaml ``prediction_fallbacks``), which fails
the episode with that reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.loop.hooks import EpisodeHook, StepView


class PredictionFallbackError(ValueError):
    """An episode in which too many predictions fell back to frozen time (one line)."""


@dataclass(frozen=True)
class FallbackLimit:
    """When an episode's prediction fallbacks fail it."""

    max_share: float
    """Of the targets predicted over the episode, the largest share that may get frozen time instead (0..1)."""
    min_predictions: int
    """Predictions an episode needs before its share is judged (a short one proves nothing)."""

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.max_share) <= 1.0:
            raise ValueError(f"prediction_fallbacks.max_share must be from 0 to 1, got {self.max_share}")
        n = self.min_predictions
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(
                f"prediction_fallbacks.min_predictions must be a whole number >= 0, got {self.min_predictions}"
            )


class FallbackWatch(EpisodeHook):
    """Counts one policy's predictions and their fallbacks over its episode (an episode hook)."""

    def __init__(self, limit: FallbackLimit) -> None:
        self.limit = limit
        self.policy = ""
        self.predicted = 0
        self.fell_back = 0

    def start(self, env, policy: str) -> None:
        self.policy, self.predicted, self.fell_back = policy, 0, 0

    def step(self, env, view: StepView) -> None:
        if view.driver is not None:
            self.predicted += int(view.info.predictions)
            self.fell_back += int(view.info.prediction_fallbacks)

    @property
    def share(self) -> float:
        return self.fell_back / self.predicted if self.predicted else math.nan

    def check(self) -> None:
        """Raise :class:`PredictionFallbackError` when the episode's share is above the limit."""
        if self.predicted >= self.limit.min_predictions and self.share > self.limit.max_share:
            raise PredictionFallbackError(
                f"{self.policy}: {self.fell_back} of {self.predicted} predictions ({self.share:.0%}) fell back "
                f"to frozen time, above prediction_fallbacks.max_share={self.limit.max_share:g}: the checkpoint's "
                "history layout does not fit the perception (see its sidecar's min_history, t_h), or raise the share"
            )
