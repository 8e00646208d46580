# The closed loop as a Gymnasium environment (controller/gym_env.py; docs/extending.md, The Gym environment):
#   import gymnasium, controller.gym_env; env = gymnasium.make("lanechange-mpc/Highway-v0", overrides=["gym.flow=dense"])
# The evaluation's config (conf/evaluate.yaml: road, traffic, perception, predictors, NMPC) plus `gym`.
defaults:
  - evaluate
  - _self_

duration: 40.0            # s of ego driving per Gymnasium episode (then truncated), highway-v0's; the road and warm-up follow it
gym:
  _target_: controller.gym_env.GymParams
  policy: frozen_time     # whose predictor feeds the NMPC's lane envelopes (a key of predictors: frozen_time, cslstm, ...)
  flow: medium            # a key of flow_defs
  duration_s: ${duration}
  warmup_s: null          # s of traffic before the ego enters (null: the evaluation's, traffic ahead of the ego all episode)
  baseline: false         # true: the paper's MPC decides (Algorithm 1 at v_ref), the action is ignored
  target_speeds_mps: [21.0, 24.0, "${decision.v_ref}", 30.0]   # m/s, the NMPC's v_ref that FASTER / SLOWER step through; it starts at v_ref
  reward:                 # highway-env's highway-v0 reward, its default weights
    _target_: controller.gym_env.RewardParams
    collision_reward: -1.0      # at a collision
    high_speed_reward: 0.4      # at speed_range_mps[1] and above, linear from speed_range_mps[0]
    right_lane_reward: 0.1      # in the rightmost lane, linear to 0 in the leftmost
    speed_range_mps: ["${control.v_min}", "${control.v_max}"]   # m/s: the NMPC's v_min, v_max (paper, Constraints: 20, 30; highway-v0's too)
    normalize_reward: true      # map [collision_reward, high_speed_reward + right_lane_reward] to [0, 1]
  observation:            # highway-env's Kinematics observation
    _target_: controller.gym_env.ObservationParams
    vehicles_count: 5          # rows: the ego and its 4 nearest perceived vehicles (highway-v0: 5)
    x_range_m: ${perception.perception_range}   # m: longitudinal distances / this (the perception's range); lateral ones / the road's width
    v_range_mps: ${control.v_max}   # m/s: velocities / this
