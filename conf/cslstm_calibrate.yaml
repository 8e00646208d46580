# python cslstm/calibrate.py [checkpoint=checkpoints/cslstm.pt] [data.root=data/sumo] [split=val]
# The equal-risk margins (prediction.margin=risk) and the validation RMSE per horizon step (lon, lat) of the
# CS-LSTM and of frozen time on the same samples,
# stored in the checkpoint's sidecar (`calibration`, the weights unchanged): the closed loop's
# prediction.margin=rmse (docs/prediction.md).
defaults:
  - data: sumo
  - predictor@frozen_time: frozen_time   # the closed loop's frozen-time predictor, same function and velocity
  - _self_
  - hydra: default

checkpoint: checkpoints/cslstm.pt
split: val

frozen_time:         # offline, the baseline predicts the dataset's future at its frame rate
  horizon: ${data.t_f}
  frame_rate_hz: ${data.frame_rate_hz}
  calibration: null
risks: [0.01, 0.02, 0.05, 0.1, 0.2]   # prediction.margin=risk: the one-sided risks the margins are fitted for (prediction.risk must be one of them)
margins:             # frozen time's equal-risk margins are binned by what its history shows now (cslstm.baselines.observed_motion)
  velocity_frames: ${frozen_time.velocity_frames}   # frames: the velocity is frozen time's own
  accel_frames: 5    # frames (0.5 s): |a_lon| is the change of the longitudinal velocity over them
  v_lat_edges: [0.05]             # m/s: lateral-tail bins of |v_lat| (below: keeping its lane)
  a_lon_edges: [0.1, 0.5, 1.0]    # m/s^2: leader and follower tails' bins of |a_lon|
  min_samples: 50    # a bin with fewer validation samples at a point takes the largest bin's margin there
