# Raw NGSIM US-101 / I-80 trajectories (feet, 10 Hz) by the rules of the reference preprocessing
# (preprocess_data.m of Deo & Trivedi 2018, conv-social-pooling; datagen/ngsim.py lists them): the same
# TrainSet/ValSet/TestSet.mat that `python cslstm/train.py data=ngsim data.root=DIR` reads.
defaults:
  - /grid@grid: ngsim       # 3 lanes x 13 cells of 15 ft (+-90 ft), lane ids growing to the right
name: ngsim
format: mat                 # the reference's layout, which conf/data/ngsim.yaml reads
files: null                 # null: every *.txt (each one of the six periods) and data portal CSV (*.csv, *.csv.gz, *.zip) in raw_dir | [name, ...]
merged_lanes:               # per road, every lane id from this one on becomes it
  us101: 6                  # US-101: auxiliary lane 6, on-ramp 7, off-ramp 8 -> 6 (I-80 keeps its ids)
labels:
  _target_: datagen.labels.LabelSpec
  lat_window: 40            # rows: a lane change within +-4 s labels the row
  lon_past: 30              # rows of past speed
  lon_future: 50            # rows of future speed
  brake_ratio: 0.8          # braking if v_fut / v_hist < 0.8 (the reference's literal ratio test)
edge:                       # a row is a sample when ...
  history_frames: 30        # ... its track's 31st frame is at most its frame (3 s of history)
  future_frames: 1          # ... and the track's last frame is after its frame + 1
split_ids: [0.7, 0.8]       # per dataset: vehicle id <= round(0.7 max id) train, <= round(0.8 max id) val, the rest test
