# python cslstm/calibrate.py [checkpoint=checkpoints/cslstm.pt] [data.root=data/sumo] [split=val]
# The validation RMSE per horizon step (lon, lat) of the CS-LSTM and of frozen time on the same samples,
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
