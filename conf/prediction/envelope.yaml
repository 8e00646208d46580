# prediction=envelope (the evaluation's default): predicted lane occupancy over the horizon (docs/prediction.md),
# every perceived vehicle in or next to the ego's lanes predicted in one call and entering the lane whose
# footprint it is predicted to overlap at each step. use=modes margin=sigma kappa=1: every maneuver mode
# with p >= p_min enters, each moved by its own spread (the CS-LSTM's sigma; frozen time, one mode, by
# its own validation RMSE), the setting `python -m controller.experiment.sweep` chose (conf/sweep.yaml,
# docs/prediction.md).
defaults:
  - paper
  - _self_

use: modes
margin: sigma
kappa: 1.0
occupancy: predicted
