# prediction=envelope (the evaluation's default): predicted lane occupancy over the horizon (docs/prediction.md),
# every perceived vehicle in or next to the ego's lanes predicted in one call and entering the lane whose
# footprint it is predicted to overlap at each step. use=modes margin=risk kappa=1: every maneuver mode
# with p >= p_min enters, each moved by the equal-risk margin of its predictor (prediction.risk, from the
# sidecar: the CS-LSTM's sigma scaled per step and tail, frozen time's per bin of the motion its history
# shows; cslstm/calibrate.py), so that both predictors are held to the same risk.
defaults:
  - paper
  - _self_

use: modes
margin: risk
kappa: 1.0
occupancy: predicted
