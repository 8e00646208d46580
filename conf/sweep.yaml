# python -m controller.experiment.sweep [--only NAME,...] [--report-only] [OVERRIDE ...]
# The prediction settings sweep that chose prediction=envelope's default (docs/prediction.md): every
# setting below is one `python controller/evaluate.py` run on the same episodes, on seeds apart from the
# evaluation's (1001..) and the recording's (42..), so the default is not tuned on the episodes it is
# reported on; with `scenarios: true` each setting also runs `suite=scenarios` (the scripted events).
# Rule (each MPC policy at its own best; controller/experiment/sweep.py::choose): per policy, the highest
# mean speed in traffic among the settings where that policy, in traffic and in the scenarios, has no
# collision and keeps its smallest rear gap at least 2b (ds_min, conf/controller/decision.yaml); speeds
# within 0.05 m/s of the best go to the fewer hard brakes in traffic, then to the setting listed first.
# Every setting names its keys (no preset), so that its overrides apply to one policy alone
# (`+policy_settings.<policy>.<key>=<value>`; the sweep prints the evaluation at the chosen settings).
out_dir: results/sweep
flows: [light, medium, dense, mixed]
seeds: [2001, 2002]
duration: 150.0
policies: [frozen_time, cslstm]
scenarios: true           # also run suite=scenarios per setting (conf/suite/scenarios.yaml), on these seeds:
scenario_seeds: [2001, 2002]   # apart from the evaluation's (suite=scenarios: 1001..), as the traffic's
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
