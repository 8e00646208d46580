# python controller/evaluate.py [suite=full|scenarios] [scenario=cut_in] [control=paper] [checkpoint=...] [flows=[...]]
#                               [seeds=[...]] [duration=...] [policies=[...]] [out_dir=...] [gui=true] [hydra/launcher=ray]
# The paper's closed-loop experiment (paper, Simulation; docs/evaluation.md): on identical traffic (same flow, same seed), the ego is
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
  - control: time_gap           # conf/control: time_gap (hinge at d0 + t_h u, Table I) or paper (d_safe = 3b); docs/control.md
  - predictor@predictors.frozen_time: frozen_time
  - predictor@predictors.cslstm: cslstm
  - prediction: envelope        # conf/prediction: envelope (predicted lanes, margins; docs/prediction.md) or paper (the paper's)
  - sumo: default
  - perturbations: default
  - gui_view: default
  - grid@dataset.grid: sumo         # dataset_out: the recorder's grid, labels and samples
  - labels@dataset.labels: default
  - samples@dataset.samples: default
  - anticipation: default       # conf/anticipation: how early each policy's prediction announced the perceived lane changes (results: anticipation_*)
  - scenario: none              # conf/scenario: none (no scripted event), cut_in, leader_brake, slow_truck; docs/scenarios.md
  - suite: default               # conf/suite: default, full, scenarios (every scenario, `scenarios` below), large, loop_data
  - source: null                # traffic=replay: the recording's source, highd or ngsim (conf/source; docs/replay.md)
  - _self_
  - traffic: sumo               # conf/traffic: sumo (SUMO's own traffic) or replay (recorded traffic, source= raw_dir=; docs/replay.md)
  - predictor: null             # predictor=constant_acceleration: one more policy from a file outside the package (docs/extending.md, Your own predictor)
  - planner: null               # planner=idm: one more policy driven by your own planner (planners.<name>; docs/extending.md, Your own planner)
  - hydra: default
  - override hydra/launcher: local   # conf/hydra/launcher/local.yaml: joblib, 2 workers

raw_dir: null        # traffic=replay: the folder of the recording's raw files (highD's XX_*.csv, NGSIM's trajectory files)
policy_settings: {}  # {policy: {prediction|control|decision: {key: value}}}: an MPC policy's own setting over the run's (each at its tuned best: conf/tuned/*.yaml, docs/evaluation.md)
planners: {}         # policies driven by a controller.loop.planner.Planner instead of the MPC (conf/planner/*.yaml)
plugins: {}          # {module: file}: Python files outside the package that a _target_ names, imported as `module` in every process (controller/loop/plugins.py)
checkpoint: checkpoints/cslstm.pt   # TorchScript export of cslstm/train.py (+ its .json sidecar)
policies: [sumo, frozen_time, cslstm]
gui: false            # true: watch it in sumo-gui (needs a display; conf/gui_view/default.yaml: what is drawn)
gui_keep_open: false  # with gui=true: sumo-gui stays open after the last policy (until its window is closed)
gui_delay_ms: 100     # with gui=true: ms of wall time per step while the ego drives (100 per 0.1 s step: real time; 0: flat out)
progress: true
resume: false       # true: continue the run in out_dir (same config and checkpoint), skipping the episodes it finished
# null, or a folder: also write what the perception saw over the episodes as a dataset in the recorder's
# format (TrainSet/ValSet/TestSet + meta.json; docs/training.md, Training data from the closed loop), for
# `python cslstm/train.py data.root=[data/sumo,DIR]`. Each episode's tracks are kept in out_dir/perceived/.
dataset_out: null
dataset:
  format: npz         # npz | mat, as the recorder's

episode:            # set per job by the sweeper below (one job = one scenario, flow and seed, every policy)
  flow: ${flows.0}
  seed: ${seeds.0}
  scenario: ${scenario.name}
# The scenarios a run sweeps: a suite's `scenarios: [...]` (their definitions in scenario_defs, e.g.
# conf/suite/scenarios.yaml), else the one `scenario=` chooses.

anticipation:       # conf/anticipation/default.yaml's trigger, in the closed loop (results: anticipation_*; docs/evaluation.md, Metrics)
  _target_: controller.loop.params.AnticipationParams

reaction:           # when the ego starts reacting to a scenario's event (results: reaction_time_s; docs/scenarios.md, Metrics)
  _target_: controller.loop.params.ReactionParams
  brake_mps2: -1.0  # m/s^2: a commanded acceleration below this is a reaction (braking)
  before_s: 3.0     # s before the event's onset (the cut-in's first lateral motion, the brake onset) a reaction is looked for
  after_s: 6.0      # s after it

ego:
  _target_: controller.loop.ego.EgoParams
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
  max_duration_s: 3600.0  # s: the longest episode accepted (its road is v_max * duration long, its warm-up grows with it)

perception:
  _target_: controller.loop.perception.PerceptionParams
  perception_range: 110.0   # m: "vehicles within 110 m" (paper, Future State Prediction)
  history_frames: 30        # "the most recent 30 frames" (+ the current one), 3 s (paper, Future State Prediction)
  track_range: 160.0        # m
  include_ego: true         # the ego is in the predictors' scene (false: the ablation without it)

loop:
  _target_: controller.loop.params.LoopParams
  settle_tol_y: 0.2         # m, decisions are taken when driving straight in the target lane (paper)
  min_gap: ${decision.ds_min}   # m, 2b: gap violations are counted below the decision's hard gap bound
  cut_in_window_s: 1.0
  context_range: 160.0
  score_horizons_frames: [10, 20, 30, 40, 50]   # the predictor's error inside the loop, 1..5 s ahead (results: prediction_rmse_{,lon_,lat_}*)
  hard_brake_mps2: 3.0              # m/s^2: decelerations beyond this count as hard brakes (hard_brakes, imposed_hard_brakes)
  lane_change_rear_window_s: 3.0    # s: the new follower after each ego lane change (rear_min_*_after_lc_*)
  phantom_brake_mps2: 2.0           # m/s^2: the ego commanding at least this deceleration ... (phantom_brakes)
  phantom_horizon_s: 3.0            # s: ... while no real vehicle in its lane or target lane comes within 2b this far ahead

prediction_fallbacks:   # an episode fails when more of its predictions than this fell back to frozen time (controller/loop/fallbacks.py)
  _target_: controller.loop.fallbacks.FallbackLimit
  max_share: 0.2          # of the targets predicted over the episode (the bundled checkpoint: none in dense traffic)
  min_predictions: 200    # predictions before the share is judged

report:             # paired statistics of the policies on identical traffic (results.json "paired", docs/evaluation.md, Paired statistics)
  _target_: controller.experiment.paired.PairedParams
  pairs: [[cslstm, frozen_time], [frozen_time, sumo]]   # per-episode differences A - B (same flow and seed)
  metrics: null           # the summary metrics to pair, e.g. [mean_speed_mps,lane_changes]; null: every one
  confidence_level: 0.95  # of the bootstrap interval of the mean difference ("ci95")
  n_resamples: 9999       # scipy.stats.bootstrap resamples
  random_state: 0         # the bootstrap's seed: the same interval on every run
  method: BCa             # scipy.stats.bootstrap's interval (the percentile interval where BCa is undefined)

clips:              # the scenes around each ego lane change, kept for the animation (controller/loop/clips.py)
  _target_: controller.loop.clips.ClipParams
  before_s: 2.5     # s before the step the ego's lane index changes (the decision is ~1 s before it)
  after_s: 2.0      # s after it (the ego is settled in the new lane ~1 s after it)
  forecast_stride: 5   # frames: the forecasts and the NMPC plan are kept every 0.5 s

animation:          # the representative episode's lane changes (controller/experiment/animation.py)
  _target_: controller.experiment.animation.AnimationParams
  policy: cslstm    # whose lane changes (else the episode's first MPC policy)
  behind_m: 40.0    # m shown behind the ego's front bumper
  ahead_m: 110.0    # m shown ahead of it
  frame_stride: 2   # one frame per 0.2 s, played at real time
  format: auto      # auto: mp4 where ffmpeg is installed, else gif | gif | mp4
  width_in: 8.0
  height_in: 2.4
  dpi: 80
  figures_lane_changes: 2   # lane changes in the copy in figures_dir (always a gif; shown in the README and docs)

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${out_dir}/.jobs
    subdir: ${hydra.job.num}
  sweeper:
    params:
      episode.scenario: ${scenario_csv:${oc.select:scenarios,null},${scenario.name}}
      episode.seed: ${csv:${seeds}}   # seed-major: every flow of a seed before the next seed, so that a run
      episode.flow: ${csv:${flows}}   # stopped part way has whole seeds over every flow
  callbacks:
    report:
      _target_: controller.experiment.callback.ReportCallback
