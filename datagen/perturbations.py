"""Random slow-downs of the surrounding traffic (project's choice; conf/perturbations/default.yaml).

IDM traffic without disturbances flows so smoothly that no vehicle ever brakes by the labels' 20 %
and constant velocity predicts it perfectly. Each simulated second every vehicle starts, with
probability ``rate_per_hour / 3600``, a slow-down to ``U(speed_factor) x speed_limit`` over
``U(duration_s)`` seconds (TraCI ``slowDown``), after which its car-following model takes over again;
the vehicles behind it react through IDM. The draws come from a seeded generator, so runs are
reproducible. The recorder and the closed-loop evaluation apply the same slow-downs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Perturbations:
    """The slow-down process (conf/perturbations/default.yaml); checked on construction."""

    rate_per_hour: float
    """Slow-downs started per vehicle and hour of driving (0: none)."""
    speed_factor: tuple[float, float]
    """Range of the slow-down's target speed, as a fraction of the speed limit."""
    duration_s: tuple[float, float]
    """Range of the time the slow-down takes (s)."""

    def __post_init__(self) -> None:
        ranges = (self.speed_factor, self.duration_s)
        if self.rate_per_hour < 0 or any(len(r) != 2 or not 0 < r[0] <= r[1] for r in ranges):
            raise ValueError(
                f"perturbations: need rate_per_hour >= 0 and increasing positive ranges, got {self}"
            )

    @classmethod
    def from_config(cls, cfg) -> Perturbations:
        """From the ``perturbations`` config node; raises ValueError (one line) on bad values."""
        return cls(float(cfg.rate_per_hour), tuple(cfg.speed_factor), tuple(cfg.duration_s))

    def apply(self, api, vehicle_ids, rng, speed_limit: float) -> int:
        """Start this second's slow-downs among ``vehicle_ids``; returns how many started."""
        if self.rate_per_hour <= 0 or not vehicle_ids:
            return 0
        ids = sorted(vehicle_ids)
        hit = np.flatnonzero(rng.random(len(ids)) < self.rate_per_hour / 3600.0)
        for i in hit:
            speed = rng.uniform(*self.speed_factor) * speed_limit
            api.vehicle.slowDown(ids[i], speed, rng.uniform(*self.duration_s))
        return len(hit)
