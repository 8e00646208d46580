# python datagen/convert.py source=ngsim|highd raw_dir=DIR [key=value ...]: raw NGSIM or highD files to the
# dataset layout of the recorder (TrainSet/ValSet/TestSet + meta.json; docs/data.md, Converting real data).
defaults:
  - source: ngsim
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

raw_dir: null                 # the folder holding the raw files (not searched recursively)
out_dir: data/${source.name}  # the folder conf/data/<source>.yaml reads; replaced whole once everything is written
format: ${source.format}      # mat: the reference TrainSet.mat layout (scipy.io) | npz: the fast layout
progress: true

hydra:
  output_subdir: null
  run:
    dir: .
