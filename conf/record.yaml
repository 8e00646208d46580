# python datagen/record.py [key=value ...]: record SUMO highway traffic as NGSIM-style tensors (docs/data.md).
defaults:
  - road: highway
  - grid: sumo
  - flow@flow_defs.light: light
  - flow@flow_defs.medium: medium
  - flow@flow_defs.dense: dense
  - flow@flow_defs.mixed: mixed
  - sumo: default
  - perturbations: default
  - labels: default
  - samples: default
  - _self_
  - hydra: default

flows: [light, medium, dense, mixed]   # names from conf/flow/; dsId = position in this list + 1
duration: 1000.0      # s of recorded traffic per flow (paper: 1000 s)
max_duration: 36000.0 # s, the largest duration and warmup_time accepted (10 h of traffic per flow, 36 x the paper's 1000 s; ~1 GB of tables per dense flow): a typo like duration=1e12 is refused instead of running for ever
warmup_time: 120.0    # s simulated before recording starts, so that the road has filled (not recorded)
seed: 42              # SUMO's seed of flow i is seed + i (the split is by time: conf/samples/default.yaml)
out_dir: data/sumo    # relative to the current directory (the repo root)
format: npz           # npz: fast uncompressed tensors | mat: the reference TrainSet.mat layout (scipy.io)
gui: false            # true: sumo-gui through TraCI (needs a display)
workers: 2            # flows simulated in parallel processes (libsumo runs one simulation per process)
progress: true
