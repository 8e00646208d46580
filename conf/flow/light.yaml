# Light highway traffic: free flow, few interactions (project's choice; the paper uses "four different flows").
vehs_per_hour: 1000      # Poisson arrivals over all three lanes
depart_speed: desired
depart_lane: random
vtypes:
  car:
    probability: 1.0
    attributes:
      vClass: passenger
      length: 5.0              # m, b (paper: every length 5 m)
      minGap: 2.5
      maxSpeed: 33.33
      accel: 2.6               # m/s^2, the ego's a_max (paper, Constraints)
      decel: 4.5               # m/s^2, the ego's -a_min
      tau: 1.2                 # s, IDM time headway
      carFollowModel: IDM      # paper, Simulation
      laneChangeModel: LC2013  # paper, Simulation
      lcKeepRight: 0           # "canceling the tendency to drive to the right" (paper)
      lcOvertakeRight: 1       # overtaking allowed on all three lanes (paper)
      lcSpeedGain: 1.0
      speedFactor: "normc(1.0,0.1,0.7,1.3)"   # heterogeneous desired speeds around the 25 m/s limit
