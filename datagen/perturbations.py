"""Random slow-downs of the surrounding traffic (project's choice; conf/perturbations/default.yaml).

IDM traffic without disturbances flows so smoothly that no vehicle ever brakes by the labels' 20 %
and constant velocity predicts it perfectly. Each simulated second every vehicle starts, with
probability ``rate_per_hour / 3600``, a slow-down to ``U(speed_factor) x speed_limit`` over
``U(duration_s)`` seconds (TraCI ``slowDown``), after which its car-following model takes over again;
the vehicles behind it react through IDM. The recorder and the closed-loop evaluation apply the same
slow-downs.

Each vehicle draws from its own generator, seeded by ``(seed, crc32 of its SUMO id)`` (numpy
``SeedSequence``; Python's ``hash`` of a string is salted per process), three numbers for every second
it is on the road whether it slows down or not. A vehicle's slow-downs therefore depend only on the seed,
its id and its time on the road, never on which other vehicles exist: the same vehicle gets the same
schedule under every closed-loop policy as long as it lives (docs/evaluation.md), and runs are
reproducible.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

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

    def process(self, seed: int, speed_limit: float) -> SlowDowns:
        """The slow-downs of one simulation run with ``seed`` on a road of ``speed_limit`` (m/s)."""
        return SlowDowns(self, int(seed), float(speed_limit))


@dataclass(frozen=True)
class SlowDown:
    """One slow-down as it was started."""

    time_s: float
    """Simulated time it started (s)."""
    speed: float
    """Target speed (m/s)."""
    duration_s: float
    """Time it takes (s)."""


def vehicle_key(vehicle_id: str) -> int:
    """A stable 32-bit key of a SUMO vehicle id, the same in every process."""
    return zlib.crc32(vehicle_id.encode())


@dataclass
class SlowDowns:
    """The slow-downs of one simulation: per-vehicle generators and the schedule they produced."""

    params: Perturbations
    seed: int
    speed_limit: float
    schedule: dict[str, list[SlowDown]] = field(default_factory=dict)
    """Every slow-down started, per SUMO vehicle id."""
    seen: dict[str, list[float]] = field(default_factory=dict)
    """First and last simulated time (s) each vehicle drew (was on the road at a perturbation second)."""
    _generators: dict[str, np.random.Generator] = field(default_factory=dict, repr=False)

    def generator(self, vehicle_id: str) -> np.random.Generator:
        """The vehicle's own generator, seeded by (seed, :func:`vehicle_key`) when it is first seen."""
        g = self._generators.get(vehicle_id)
        if g is None:
            g = np.random.default_rng(np.random.SeedSequence([self.seed, vehicle_key(vehicle_id)]))
            self._generators[vehicle_id] = g
        return g

    def active(self, vehicle_id: str, time_s: float) -> bool:
        """Whether the vehicle is in a slow-down now, at ``time_s`` (the last one it started has not run its
        duration yet)."""
        last = self.schedule.get(vehicle_id)
        return bool(last) and last[-1].time_s <= time_s <= last[-1].time_s + last[-1].duration_s

    def apply(self, api, vehicle_ids) -> int:
        """Start this second's slow-downs among ``vehicle_ids`` (the vehicles on the road now; call once
        per simulated second); returns how many started."""
        p = self.params
        if p.rate_per_hour <= 0:
            return 0
        ids = list(vehicle_ids)
        for gone in self._generators.keys() - set(ids):  # left the road: its generator is not needed again
            del self._generators[gone]
        started = 0
        now = float(api.simulation.getTime())
        (v_lo, v_hi), (d_lo, d_hi) = p.speed_factor, p.duration_s
        for vid in ids:
            u_start, u_speed, u_duration = self.generator(vid).random(3)
            self.seen.setdefault(vid, [now, now])[1] = now
            if u_start >= p.rate_per_hour / 3600.0:
                continue
            speed = (v_lo + (v_hi - v_lo) * u_speed) * self.speed_limit
            duration = d_lo + (d_hi - d_lo) * u_duration
            api.vehicle.slowDown(vid, speed, duration)
            self.schedule.setdefault(vid, []).append(SlowDown(now, float(speed), float(duration)))
            started += 1
        return started
