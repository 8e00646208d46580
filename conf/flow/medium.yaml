# Medium highway traffic (project's choice).
defaults:
  - /vtype@vtypes.car.attributes: car
  - _self_

vehs_per_hour: 1600
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 1.0
