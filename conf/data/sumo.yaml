# The recorder's SUMO dataset (datagen/record.py): metres, 10 Hz, the paper's 3 x 49 grid of 4.5 m.
defaults:
  - /grid@grid: sumo
root: data/sumo       # a dataset folder, or a list of them used together: root=[data/sumo,data/loop]
format: null           # null: detect (TrainSet.npz, else TrainSet.mat) | npz | mat
require_meta: true    # the folder must hold the meta.json the recorder writes (units, grid, each split file's SHA-256, checked on load)
units: m               # must match meta.json units.length
frame_rate_hz: 10      # must match meta.json
t_h: 30                # history frames (+ the current one), paper: "the most recent 30 frames"
t_f: 50                # future frames, paper: 50 (5 s)
# d_s = 2 (16 history / 25 future points), as the reference on NGSIM. SUMO's trajectories are smooth
# (IDM, lane changes over 3 s), so 0.2 s points lose nothing (the predictor interpolates to 0.1 s), and
# it halves the encoder and decoder steps of d_s = 1. d_s = 5 would be faster still, but coarsens the
# velocity the model sees (and the constant-velocity residual uses) to 0.5 s differences.
d_s: 2
# Project's choice: the last history point is 1 frame (0.1 s) before now and the others every d_s before it,
# so the model's constant-velocity base is the velocity over the last 0.1 s, as frozen time's (d_s: the
# reference's layout, every d_s up to now; cslstm/model.py history_offsets).
last_step: 1
# Partial histories (project's choice; t_h: the reference's full histories only): a vehicle with at least
# this many frames (1 s) of history is used, target or neighbour, its unobserved points NaN and padded by
# the model, as the closed loop passes a vehicle that appeared less than 3 s ago (cslstm/data.py).
min_history: 10
partial_share: 0.2     # share of the training samples whose target history is cut to U{min_history .. t_h - 1} frames (seeded)
sigma_min: 0.01        # m, floor of the predicted standard deviations: SUMO's lateral position is exact while a car keeps its lane, so the NLL would otherwise drive sigma to 0
batch_size: 128        # reference
eval_batch_size: 512
num_workers: 0         # batches are gathered vectorised (~1 ms); workers only add IPC on 2 cores
