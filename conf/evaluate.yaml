# python controller/evaluate.py [suite=full] [checkpoint=...] [flows=[...]] [seeds=[...]] [duration=...]
#                               [policies=[...]] [out_dir=...] [gui=true]
# The paper's closed-loop experiment (paper, Simulation; README, 3.): on identical traffic (same flow, same seed), the ego is
# driven by SUMO's own driver (sumo), by MPC + frozen-time prediction and by MPC + CS-LSTM prediction.
# Episodes are (flow, seed) pairs, run in parallel through Hydra's multirun (joblib launcher here; the
# same config runs on the Ray or submitit launchers); every policy of an episode runs in the same job.
defaults:
  - road: highway
  - flow@flow_defs.light: light
  - flow@flow_defs.medium: medium
  - flow@flow_defs.dense: dense
  - flow@flow_defs.mixed: mixed
  - controller/vehicle@vehicle
  - controller/decision@decision
  - controller/control@control
  - predictor@predictors.frozen_time: frozen_time
  - predictor@predictors.cslstm: cslstm
  - sumo: default
  - perturbations: default
  - grid@dataset.grid: sumo         # dataset_out: the recorder's grid, labels and samples
  - labels@dataset.labels: default
  - samples@dataset.samples: default
  - suite: default
  - _self_
  - hydra: default
  - override hydra/launcher: local   # conf/hydra/launcher/local.yaml: joblib, 2 workers

checkpoint: checkpoints/cslstm.pt   # TorchScript export of cslstm/train.py (+ its .json sidecar)
policies: [sumo, frozen_time, cslstm]
gui: false
progress: true
# null, or a folder: also write what the perception saw over the episodes as a dataset in the recorder's
# format (TrainSet/ValSet/TestSet + meta.json; README, Training data from the closed loop), for
# `python cslstm/train.py data.root=[data/sumo,DIR]`. Each episode's tracks are kept in out_dir/perceived/.
dataset_out: null
dataset:
  format: npz         # npz | mat, as the recorder's

episode:            # set per job by the sweeper below (one job = one flow and seed, every policy)
  flow: ${flows.0}
  seed: ${seeds.0}

ego:
  _target_: controller.loop.sumo_env.EgoParams
  length: ${decision.b}   # m, b (paper, Lane-change Decision, Constraints)
  width: 1.8         # m
  v_ref: ${decision.v_ref}
  depart_x: 600.0    # m, after the road's 400 m warm-up section
  depart_lane: 1
  depart_speed: 25.0
  sumo_attributes:   # the ego under the `sumo` policy: the surrounding cars' driver at the ego's desired speed
    carFollowModel: IDM
    laneChangeModel: LC2013
    lcKeepRight: 0
    lcOvertakeRight: 1
    lcSpeedGain: 1.0
    accel: ${decision.a_max}   # a_max (paper, Constraints)
    decel: ${neg:${decision.a_min}}   # -a_min
    tau: 1.2
    minGap: 2.5
    maxSpeed: ${control.v_max}   # v_max (paper, Constraints)
    speedFactor: ${ratio:${decision.v_ref},${road.speed_limit}}   # v_ref / the speed limit: exactly v_ref, as the MPC policies
    speedDev: 0.0              # no random spread

evaluation:
  road_margin_m: 600.0    # road length = ego.depart_x + v_max * duration + this
  traffic_ahead_m: 300.0  # traffic runs (depart_x + (v_max - speed_limit) * duration + this) / speed_limit
  warmup_margin_s: 30.0   #   + this before the ego enters, so there is traffic ahead of it all episode
  traffic_tail_s: 120.0   # s of traffic demand after the episode's end

perception:
  _target_: controller.loop.perception.PerceptionParams
  perception_range: 110.0   # m: "vehicles within 110 m" (paper, Future State Prediction)
  history_frames: 30        # "the most recent 30 frames" (+ the current one), 3 s (paper, Future State Prediction)
  track_range: 160.0        # m

loop:
  _target_: controller.loop.episode.LoopParams
  settle_tol_y: 0.2         # m, decisions are taken when driving straight in the target lane (paper)
  min_gap: ${decision.ds_min}   # m, 2b: gap violations are counted below the decision's hard gap bound
  cut_in_window_s: 1.0
  context_range: 160.0
  score_horizons_frames: [10, 20, 30, 40, 50]   # the predictor's error inside the loop, 1..5 s ahead (results: prediction_rmse_{,lon_,lat_}*)

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${out_dir}/.jobs
    subdir: ${hydra.job.num}
  sweeper:
    params:
      episode.flow: ${csv:${flows}}
      episode.seed: ${csv:${seeds}}
  callbacks:
    report:
      _target_: controller.experiment.callback.ReportCallback
