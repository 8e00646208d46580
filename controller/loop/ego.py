"""The ego vehicle's parameters (conf/evaluate.yaml ``ego``), shared by the SUMO side and the driver."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EgoParams:
    """The ego vehicle (conf/evaluate.yaml ``ego``)."""

    length: float  # m, b (paper, Table II set-up)
    width: float  # m
    v_ref: float  # m/s, desired speed (paper, Table I v_ref)
    depart_x: float  # m, where the ego enters (after the road's warm-up section)
    depart_lane: int  # lane index (0 = rightmost)
    depart_speed: float  # m/s
    sumo_attributes: tuple  # vType attributes of the ego under the ``sumo`` policy (IDM, LC2013, ...)
