# Medium highway traffic (project's choice).
vehs_per_hour: 1600
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 1.0
    attributes:
      vClass: passenger
      length: 5.0
      minGap: 2.5
      maxSpeed: 33.33
      accel: 2.6
      decel: 4.5
      tau: 1.2
      carFollowModel: IDM
      laneChangeModel: LC2013
      lcKeepRight: 0
      lcOvertakeRight: 1
      lcSpeedGain: 1.0
      speedFactor: "normc(1.0,0.1,0.7,1.3)"
