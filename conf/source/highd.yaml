# highD recordings (XX_tracks.csv, XX_tracksMeta.csv, XX_recordingMeta.csv; metres, 25 Hz) in the
# recorder's frame and rules (datagen/highd.py): 10 Hz, front bumper, lateral left positive, lanes from the
# markings, the recorder's labels, anchor rows and grid. `python cslstm/train.py data=highd data.root=DIR`.
defaults:
  - /grid@grid: sumo        # the paper's 3 x 49 cells of 4.5 m (+-108 m): the closed loop's grid (conf/data/highd.yaml says why)
name: highd
format: npz
recordings: null            # null: every recording in raw_dir | [1, 2, ...]
frame_rate_hz: 10           # Hz after resampling: the recorder's 0.1 s frames
labels:                     # the recorder's (conf/record.yaml labels)
  _target_: datagen.labels.LabelSpec
  lat_window: 40            # frames: a lane change within +-4 s labels the row (Deo & Trivedi 2018)
  lon_past: 30              # frames of past speed
  lon_future: 50            # frames of future speed
  brake_ratio: 0.8          # braking if future mean speed < 0.8 x past mean speed
samples:                    # the recorder's anchor rows (conf/record.yaml samples)
  history_frames: 30        # t_h: every sample has 3 s of history
  min_future_frames: 1      # and at least one frame of future
  anchor_stride: 10         # one anchor row per vehicle and second (neighbouring 0.1 s rows are near-duplicates)
split:
  by: time                  # time: each recording's first 70 % of time train, next 10 % val, last 20 % test, a vehicle in the split its whole track lies in | recording: whole recordings in id order
  fractions: [0.7, 0.1, 0.2]
