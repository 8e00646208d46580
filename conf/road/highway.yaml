# Straight 3-lane highway (paper, Simulation; the coordinates: docs/data.md and datagen/road.py).
# Lane 0 is the rightmost; centers at y = -8.0, -4.8, -1.6 m; road edges y_min = -9.6, y_max = 0 (paper, Constraints).
_target_: datagen.road.Road
n_lanes: 3
lane_width: 3.2        # m, SUMO's default lane width
length: 2400.0         # m: 400 m warm-up + 2000 m recorded (> 60 s at 30 m/s)
warmup: 400.0          # m at the start of the road that is simulated but not recorded
speed_limit: 25.0      # m/s, lane speed limit; desired speed = limit x speedFactor (conf/flow), so v_ref = 27 m/s is "slightly higher than the surrounding vehicles" (paper)
