# A car just ahead in a neighbour lane closes on a slower vehicle ahead of it; the ego's lane beside it has
# room, and SUMO's own lane-change model (LC2013) decides when the car changes into it; docs/scenarios.md.
_target_: controller.loop.scenarios.CutInTraffic
name: cut_in_traffic
start_s: 8.0          # s after the policy takes over: the two vehicles are inserted
side: left            # the neighbour lane (left: +1; the other side where the ego's lane has none)
ahead_m: 25.0         # m, the car's front bumper ahead of the ego's front bumper (behind the slower vehicle)
faster_mps: 2.0       # m/s above the ego's speed at insertion: the car's speed and desired speed
slow_ahead_m: 30.0    # m, the slower vehicle's rear ahead of the car's front bumper at insertion
slow_slower_mps: 8.0  # m/s below the ego's speed at insertion: the slower vehicle's speed
slow_decel_mps2: 3.0  # m/s^2: inserted at the ego's speed (where SUMO finds room), it slows down at this rate
length: 5.0           # m, a car
lane_change:          # the car's LC2013 parameters (SUMO's names): the flows' (conf/flow/) except
  lcSpeedGain: 10.0       # eager to gain speed: it changes while it is still ahead of the ego (the flows' 1.0
                          # waits behind the slower vehicle until the ego has passed)
  lcSpeedGainRight: 1.0   # SUMO's default 0.1 makes a change to the right for speed ten times less eager
  lcAssertive: 3.0        # accepts the gap ahead of the ego (SUMO's default 1.0)
  lcKeepRight: 0.0
  lcOvertakeRight: 1.0
max_wait_s: 15.0      # s after insertion: no change into the ego's lane by then is a missed event
retry_s: 2.0          # s: each insertion retried each step this long while SUMO finds no room
retry_step_m: 5.0     # m further ahead at each retry (the car: never closer than half slow_ahead_m to the slower vehicle)
retry_steps: 8        # at most this many steps further ahead
