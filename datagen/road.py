"""Lane geometry of the straight highway: the one place every stage takes it from.

SUMO's edge runs along +x; lanes are spread to the right of the edge's line (y = 0), so with
``n_lanes`` lanes of ``lane_width`` the rightmost lane (index 0) has its center at
``-(n_lanes - 0.5) * lane_width`` and the road occupies ``[y_min, y_max] = [-n_lanes * w, 0]``
(the paper's y_min = -9.6 m, y_max = 0 m for 3 lanes of 3.2 m). Lane index grows to the left:
a left change is ``l_sw = +1`` (paper, Algorithm 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEFT = 1
"""Lane-index step of a change to the left (``l_sw = +1``); a right change is ``-LEFT``."""


@dataclass(frozen=True)
class Road:
    """A straight multi-lane highway segment; the defaults are conf/road/highway.yaml's."""

    n_lanes: int = 3
    """Lanes (paper, Simulation: three)."""
    lane_width: float = 3.2
    """Lane width (m), SUMO's default."""
    length: float = 2400.0
    """Road length (m)."""
    warmup: float = 400.0
    """Length (m) at the start of the road that is simulated but not recorded."""
    speed_limit: float = 25.0
    """Lane speed limit (m/s); a vehicle's desired speed is this times its vType's speedFactor."""

    def __post_init__(self) -> None:
        if self.n_lanes < 1 or self.lane_width <= 0 or self.length <= self.warmup or self.warmup < 0:
            raise ValueError(f"road: need n_lanes >= 1, lane_width > 0 and 0 <= warmup < length, got {self}")

    @property
    def y_min(self) -> float:
        """Right road edge (paper: y_min)."""
        return -self.n_lanes * self.lane_width

    @property
    def y_max(self) -> float:
        """Left road edge (paper: y_max)."""
        return 0.0

    def lane_center(self, lane: int | np.ndarray) -> float | np.ndarray:
        """Lateral position of a lane's center line; lane 0 is the rightmost."""
        return -(self.n_lanes - np.asarray(lane, dtype=float) - 0.5) * self.lane_width

    def lane_of(self, y: float | np.ndarray) -> int | np.ndarray:
        """Index of the lane that contains lateral position ``y`` (clipped to the road)."""
        lane = np.floor((np.asarray(y, dtype=float) - self.y_min) / self.lane_width).astype(int)
        lane = np.clip(lane, 0, self.n_lanes - 1)
        return int(lane) if lane.ndim == 0 else lane

    @property
    def lane_widths(self) -> tuple[float, ...]:
        """Each lane's width (m), lane 0 (the rightmost) first."""
        return (float(self.lane_width),) * self.n_lanes

    def lane_bounds(self, lane: int) -> tuple[float, float]:
        """A lane's right and left edges (lateral positions, m)."""
        lo = float(self.lane_center(lane)) - self.lane_widths[lane] / 2.0
        return lo, lo + self.lane_widths[lane]

    def has_lane(self, lane: int) -> bool:
        return 0 <= lane < self.n_lanes
