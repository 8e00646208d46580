# prediction=paper: the predictions reach the MPC as in the paper (Future State Prediction, Lane-change
# Decision): the most likely maneuver's mean, no margin, each vehicle in the lane it is in now, as a
# point, over the whole horizon; the leaders and followers are those of the current lanes (docs/prediction.md).
_target_: controller.loop.lanes.PredictionParams
use: most_likely    # most_likely | weighted | modes
p_min: 0.1          # with use=modes: the smallest probability of a mode that enters the envelope
margin: none        # none | rmse (the predictor's own validation RMSE per step) | sigma (the CS-LSTM's spread) | risk (equal-risk margins)
risk: 0.05          # with margin=risk: the one-sided probability per horizon step that the real vehicle comes closer than its margin (a leader's rear behind, a follower's front ahead, the footprint beyond the widened one); one of the sidecar's calibrated risks (python cslstm/calibrate.py risks=[...])
kappa: 0.0          # a leader moved back, a follower forward, by kappa x margin (and the footprint widened)
occupancy: current  # current: each vehicle's lane now (the paper's) | predicted: its footprint at every step
lane_reach: 2       # lanes: every perceived vehicle at most this many lanes from the ego's is predicted
default_width: 1.8  # m, a vehicle's width where the perception gives none (the cars' SUMO width)
