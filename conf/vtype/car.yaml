# Passenger car of the surrounding traffic: SUMO vType attributes, written into the routes file as they are.
# Driver (paper, Simulation): IDM car following, LC2013 lane changing without the tendency to keep right,
# overtaking allowed on every lane. conf/flow/*.yaml compose it with their share of the flow.
vClass: passenger
length: 5.0              # m: every vehicle is 5 m long, as the ego (b, paper, Lane-change Decision, Constraints)
minGap: 2.5
maxSpeed: 33.33
accel: 2.6               # m/s^2, as the ego's a_max (paper, Lane-change Decision, Constraints)
decel: 4.5               # m/s^2, as the ego's -a_min
tau: 1.2                 # s, IDM time headway
carFollowModel: IDM      # paper, Simulation
laneChangeModel: LC2013  # paper, Simulation
lcKeepRight: 0           # "canceling the tendency to drive to the right" (paper, Simulation)
lcOvertakeRight: 1       # overtaking allowed on all three lanes (paper, Simulation)
lcSpeedGain: 1.0
speedFactor: "normc(1.0,0.1,0.7,1.3)"   # heterogeneous desired speeds around the 25 m/s limit
