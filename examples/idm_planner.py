"""A planner from outside the package: the Intelligent Driver Model in the ego's lane, steering on its
center (docs/extending.md, Your own planner). It never changes lanes.

Longitudinal: IDM (Treiber, Hennecke, Helbing 2000) on the perceived leader of the own lane,
``a = a_max (1 - (u / v0)^4 - (s* / s)^2)`` with ``s* = s0 + u T + u (u - u_l) / (2 sqrt(a_max b))``.
Lateral: the steering that makes the lateral offset ``e`` from the lane center and the heading ``phi``
decay as a damped second-order system, ``delta = L / u^2 (-k_y e - k_phi u phi)`` (kinematic bicycle,
wheelbase ``L``).

Run it beside the others: ``python controller/evaluate.py planner=idm`` (conf/planner/idm.yaml).
"""

from __future__ import annotations

import math

from controller.loop.planner import Plan, Planner, PlannerScene
from controller.mpc.vehicle import State


class IDMPlanner(Planner):
    name = "idm"

    def __init__(
        self, v0: float, T: float, s0: float, a_max: float, b: float, l_f: float, l_r: float, k_y: float, k_phi: float
    ) -> None:
        """``v0`` m/s desired speed, ``T`` s time gap, ``s0`` m standstill gap, ``a_max`` / ``b`` m/s^2
        acceleration / comfortable deceleration; ``l_f + l_r`` m the wheelbase; ``k_y`` 1/s^2, ``k_phi`` 1/s the
        lateral gains."""
        self.v0, self.T, self.s0, self.a_max, self.b = v0, T, s0, a_max, b
        self.wheelbase, self.k_y, self.k_phi = l_f + l_r, k_y, k_phi

    def plan(self, s: PlannerScene) -> Plan:
        u, phi = s.X[State.u], s.X[State.phi]
        a = self.a_max * (1.0 - (u / self.v0) ** 4)
        leader = s.nbrs.leaders.get(0)
        if leader is not None:
            s_star = self.s0 + u * self.T + u * (u - leader.speed) / (2.0 * math.sqrt(self.a_max * self.b))
            a -= self.a_max * (max(s_star, 0.0) / max(leader.gap, 0.1)) ** 2
        e = s.X[State.y] - float(s.road.lane_center(s.lane))
        uu = max(u, 1.0)
        delta = self.wheelbase / uu**2 * (-self.k_y * e - self.k_phi * uu * phi)
        return Plan(a=a, delta=delta, target_lane=s.lane)
