# python -m datagen.lane_changes [root=...] [out=FILE.json]: the recording's lane changes per flow and 1000 s and
# what they gain (datagen/lane_changes.py; docs/training.md).
defaults:
  - _self_
  - hydra: default

root: data/sumo        # a recorder output folder (meta.json + TrainSet/ValSet/TestSet)
out: null              # null: print only | a JSON file for the report
decision_s: 1.0        # s before the crossing at which the lanes' speeds are read (the lateral motion starts ~1.4 s before it)
lead_range_m: 100.0    # m: a vehicle further ahead than this does not set its lane's speed
gain_mps: 0.5          # m/s: a target lane faster than the old one by more than this is a speed-gain change
