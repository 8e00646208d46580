# python -m controller.experiment.sweep [--only NAME,...] [--report-only] [OVERRIDE ...]
# The prediction settings sweep that chose prediction=envelope's default (docs/prediction.md): every
# setting below is one `python controller/evaluate.py` run on the same episodes, on seeds apart from the
# evaluation's (1001..) and the recording's (42..), so the default is not tuned on the episodes it is
# reported on; with `scenarios: true` each setting also runs `suite=scenarios` (the scripted events).
# Rule: the highest cslstm mean speed in traffic among the settings where, in traffic and in the
# scenarios, no MPC policy collides, the cslstm's time below the hard gap 2b (gap_violation_s) is no more
# than frozen time's under the same setting (the same plumbing, its own prediction) and its smallest rear
# gap is at least 2b (ds_min, conf/controller/decision.yaml).
out_dir: results/sweep
flows: [light, medium, dense, mixed]
seeds: [2001, 2002]
duration: 150.0
policies: [frozen_time, cslstm]
scenarios: true           # also run suite=scenarios per setting (conf/suite/scenarios.yaml)
reference: paper          # the setting the others are paired with, per policy
settings:                 # name: evaluate.py overrides (each names use, margin and kappa: independent of the default)
  paper: [prediction=paper]
  most_likely_none: [prediction.use=most_likely, prediction.margin=none, prediction.kappa=1.0]
  most_likely_rmse_k0.5: [prediction.use=most_likely, prediction.margin=rmse, prediction.kappa=0.5]
  most_likely_rmse_k1: [prediction.use=most_likely, prediction.margin=rmse, prediction.kappa=1.0]
  most_likely_rmse_k2: [prediction.use=most_likely, prediction.margin=rmse, prediction.kappa=2.0]
  weighted_rmse_k1: [prediction.use=weighted, prediction.margin=rmse, prediction.kappa=1.0]
  modes_rmse_k1: [prediction.use=modes, prediction.margin=rmse, prediction.kappa=1.0]
  most_likely_sigma_k1: [prediction.use=most_likely, prediction.margin=sigma, prediction.kappa=1.0]
  modes_sigma_k1: [prediction.use=modes, prediction.margin=sigma, prediction.kappa=1.0]
