# A slow heavy vehicle ahead in the ego's lane, the neighbour lanes busy with cars around the ego, so the
# gap the ego changes into matters; docs/scenarios.md. Event time: the truck's insertion, inside the
# perception range (it is perceived from that step on); it is inserted at the ego's speed and slows down.
_target_: controller.loop.scenarios.SlowTruck
name: slow_truck
start_s: 8.0               # s after the policy takes over: truck and cars are inserted
ahead_m: 90.0              # m, the truck's rear ahead of the ego's front bumper (inside the 110 m perception range)
speed_mps: 15.0            # m/s, the truck's speed
slow_decel_mps2: 1.5       # m/s^2: inserted at the ego's speed (where SUMO finds room), it slows to speed_mps at this rate
length: 12.0               # m, the truck's length
decel_mps2: 4.0            # m/s^2, the truck's maximum deceleration
neighbour_offsets_m: [-50.0, -20.0, 10.0, 40.0]   # m, the cars' front bumpers in each neighbour lane, from the ego's
neighbour_speed_mps: 22.0  # m/s, their speed: faster than the truck, slower than the ego
neighbour_length: 5.0      # m
retry_s: 2.0               # s: the truck's insertion retried each step this long while SUMO finds no room
retry_step_m: 5.0          # m further ahead at each retry
retry_steps: 4             # at most this many steps further ahead (20 m: the truck's rear stays inside 110 m)
