# python cslstm/analysis.py [checkpoint=...] [data.root=...] [split=test]
# Where the test split's prediction error comes from (docs/training.md, Test split): the calm samples' share of the samples
# and of frozen time's squared error at the horizon, and the median short-horizon errors. The checkpoint,
# data and frozen time are cslstm/evaluate.py's (conf/cslstm_evaluate.yaml).
defaults:
  - cslstm_evaluate
  - _self_

horizon_s: 5.0           # s, where frozen time's squared error is split into calm and other samples
short_horizon_s: 1.0     # s, the median errors' horizon
calm_window_s: 1.0       # s: the sample's own last second (10 Hz positions)
calm_accel_mps2: 0.5     # m/s^2: |longitudinal acceleration| below this throughout that second is "calm"
