# Dense highway traffic, near capacity: frequent car following and gap seeking (project's choice).
defaults:
  - /vtype@vtypes.car.attributes: car
  - _self_

vehs_per_hour: 2400
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 1.0
