# The community's NGSIM preprocessing (Deo & Trivedi's preprocess_data.m: TrainSet.mat, ValSet.mat,
# TestSet.mat with traj and tracks): feet, 10 Hz, 3 x 13 grid of 15 ft, lane ids growing to the right.
# The reference settings: history 30, future 50 frames, down-sampling 2. Usage: data=ngsim data.root=DIR
defaults:
  - /grid@grid: ngsim
root: data/ngsim
format: mat
require_meta: false    # the reference NGSIM preprocessing's .mat files have no meta.json (a converted set's is checked when present)
units: ft
frame_rate_hz: 10
t_h: 30
t_f: 50
d_s: 2
last_step: ${.d_s}     # the reference's history layout, every d_s up to now (conf/data/sumo.yaml)
min_history: ${.t_h}   # full histories only, as the reference
partial_share: 0.0
sigma_min: 0.03        # ft (~1 cm)
batch_size: 128
eval_batch_size: 512
num_workers: 0
