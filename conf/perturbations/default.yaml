# Random slow-downs that make the traffic brake (project's choice; datagen/perturbations.py), the same in the
# recording and in the closed-loop evaluation.
rate_per_hour: 20         # slow-downs started per vehicle and hour of driving
speed_factor: [0.4, 0.8]  # target speed as a fraction of the speed limit
duration_s: [2.0, 5.0]    # s the slow-down takes
