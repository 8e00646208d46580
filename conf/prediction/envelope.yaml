# prediction=envelope (the evaluation's default): predicted lane occupancy over the horizon (README 3.),
# every perceived vehicle in or next to the ego's lanes predicted in one call and entering the lane whose
# footprint it is predicted to overlap at each step, with margins from each predictor's own measured
# error. Which (use, margin, kappa) gives the best speed at no loss of safety is still to be measured
# (README 3., Predicted lanes): the values below are a provisional choice, the predictors' own RMSE at one
# margin.
defaults:
  - paper
  - _self_

use: most_likely
margin: rmse
kappa: 1.0
occupancy: predicted
