# python -m controller.experiment.sweep [--only NAME,...] [--report-only] [OVERRIDE ...]
# The prediction settings sweep that chose prediction=envelope's default (README, Predicted lanes): every
# setting below is one `python controller/evaluate.py` run on the same episodes, on seeds apart from the
# evaluation's (1001..) and the recording's (42..), so the default is not tuned on the episodes it is
# reported on; with `scenarios: true` each setting also runs `suite=scenarios` (the scripted events).
# Rule: the highest cslstm mean speed in traffic among the settings where no MPC policy collides, in
# traffic or in the scenarios, and the cslstm's time below the hard gap 2b (gap_violation_s) and its hard
# brakes are, in each, no more than under `reference`.
out_dir: results/sweep
flows: [light, medium, dense, mixed]
seeds: [2001, 2002]
duration: 150.0
policies: [frozen_time, cslstm]
scenarios: true           # also run suite=scenarios per setting (conf/suite/scenarios.yaml)
reference: paper          # the setting the others are compared with (paired, per policy)
settings:                 # name: evaluate.py overrides
  paper: [prediction=paper]
  most_likely_none: [prediction.margin=none]
  most_likely_rmse_k0.5: [prediction.kappa=0.5]
  most_likely_rmse_k1: [prediction.kappa=1.0]
  most_likely_rmse_k2: [prediction.kappa=2.0]
  weighted_rmse_k1: [prediction.use=weighted]
  modes_rmse_k1: [prediction.use=modes]
  most_likely_sigma_k1: [prediction.margin=sigma]
  modes_sigma_k1: [prediction.use=modes, prediction.margin=sigma]
