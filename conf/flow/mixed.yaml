# Mixed traffic: medium flow with 15 % slower heavy vehicles (project's choice; SPEC: "with trucks, use the actual length").
vehs_per_hour: 1600
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 0.85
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
  truck:
    probability: 0.15
    attributes:
      vClass: truck
      length: 12.0
      minGap: 3.0
      maxSpeed: 23.0
      accel: 1.3
      decel: 4.0
      tau: 1.5
      carFollowModel: IDM
      laneChangeModel: LC2013
      lcKeepRight: 0
      lcOvertakeRight: 1
      lcSpeedGain: 1.0
      speedFactor: "normc(0.85,0.05,0.7,1.0)"
