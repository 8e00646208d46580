# Mixed traffic: the medium flow with 15 % slower heavy vehicles (project's choice).
defaults:
  - /vtype@vtypes.car.attributes: car
  - /vtype@vtypes.truck.attributes: truck
  - _self_

vehs_per_hour: 1600
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 0.85
  truck:
    probability: 0.15
