# A car just ahead in a neighbour lane, slower than the ego, changes into the ego's lane with a short gap,
# with SUMO's normal lateral motion (sumo.lanechange_duration); docs/scenarios.md.
_target_: controller.loop.scenarios.CutIn
name: cut_in
start_s: 8.0         # s after the policy takes over: the car is inserted
side: left           # the neighbour lane it starts in (left: +1; the other side where the ego's lane has none)
ahead_m: 28.0        # m, its front bumper ahead of the ego's front bumper at insertion (its rear 23 m ahead)
slower_mps: 3.0      # m/s below the ego's speed at insertion, held as its desired speed
length: 5.0          # m, a car
trigger_gap_m: 15.0  # m: it starts the lane change once its rear is this close ahead of the ego's front
max_wait_s: 8.0      # s after insertion: it starts the lane change by then whatever the gap
retry_s: 2.0         # s: insertion retried each step this long while SUMO finds no room (a car too close behind)
retry_step_m: 5.0    # m further ahead at each retry, both neighbour lanes tried at each position
retry_steps: 8       # at most this many steps further ahead (40 m)
