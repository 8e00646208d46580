# highD converted by `python datagen/convert.py source=highd raw_dir=DIR` (metres, 10 Hz). Usage:
# data=highd data.root=DIR. The grid is the paper's (3 x 49 cells of 4.5 m, +-108 m), not the NGSIM
# reference's 3 x 13 of 15 ft (+-27 m): highD's free-flowing traffic at ~30 m/s covers 27 m in under a
# second, highD's ~420 m of road hold the +-108 m, and a model trained on it has the grid, units and frame
# rate of the closed loop (controller/), which refuses any other.
defaults:
  - /grid@grid: sumo
root: data/highd
format: null           # null: detect (TrainSet.npz, else TrainSet.mat) | npz | mat
require_meta: true    # the folder must hold the meta.json the converter writes (units, grid, each split file's SHA-256, checked on load)
units: m               # must match meta.json units.length
frame_rate_hz: 10      # must match meta.json
t_h: 30
t_f: 50
d_s: 2
last_step: ${.d_s}     # the reference's history layout, every d_s up to now (conf/data/sumo.yaml)
min_history: ${.t_h}   # full histories only, as the reference
partial_share: 0.0
sigma_min: 0.01        # m, floor of the predicted standard deviations
batch_size: 128
eval_batch_size: 512
num_workers: 0
