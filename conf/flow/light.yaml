# Light highway traffic: free flow, few interactions (project's choice; the paper uses "four different flows").
defaults:
  - /vtype@vtypes.car.attributes: car
  - _self_

vehs_per_hour: 1000      # Poisson arrivals over all three lanes
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 1.0
