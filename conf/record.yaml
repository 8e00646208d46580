# python datagen/record.py [key=value ...]: record SUMO highway traffic as NGSIM-style tensors (README, 1.).
defaults:
  - road: highway
  - grid: sumo
  - flow@flow_defs.light: light
  - flow@flow_defs.medium: medium
  - flow@flow_defs.dense: dense
  - flow@flow_defs.mixed: mixed
  - sumo: default
  - perturbations: default
  - _self_
  - hydra: default

flows: [light, medium, dense, mixed]   # names from conf/flow/; dsId = position in this list + 1
duration: 1000.0      # s of recorded traffic per flow (paper: 1000 s)
warmup_time: 120.0    # s simulated before recording starts, so that the road has filled (not recorded)
seed: 42              # SUMO's seed of flow i is seed + i; the split's permutation also derives from it
out_dir: data/sumo    # relative to the current directory (the repo root)
format: npz           # npz: fast uncompressed tensors | mat: the reference TrainSet.mat layout (scipy.io)
gui: false            # true: sumo-gui through TraCI (needs a display)
workers: 2            # flows simulated in parallel processes (libsumo runs one simulation per process)
progress: true

labels:               # the reference preprocessing's maneuver windows (Deo & Trivedi 2018), in frames
  _target_: datagen.labels.LabelSpec
  lat_window: 40      # frames: a lane change within +-4 s labels the row
  lon_past: 30        # frames of past speed
  lon_future: 50      # frames of future speed
  brake_ratio: 0.8    # braking if future mean speed < 0.8 x past mean speed

samples:
  _target_: datagen.tables.SampleSpec
  history_frames: 30      # t_h: every sample has the 30 frames (3 s) of history the predictor takes (paper, Future State Prediction)
  min_future_frames: 1    # and at least one frame of future
  anchor_stride: 10       # one anchor row per vehicle per second: neighbouring 0.1 s rows are near-duplicates; ~140k rows in all at the defaults
  split: [0.7, 0.1, 0.2]  # train/val/test by vehicle within each flow
