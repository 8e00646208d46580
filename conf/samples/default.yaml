# Which anchor rows become samples and how they are split (datagen/tables.py): the recorder's and the closed
# loop's dataset export (conf/evaluate.yaml dataset_out).
_target_: datagen.tables.SampleSpec
history_frames: 30      # t_h: every sample has the 30 frames (3 s) of history the predictor takes (paper, Future State Prediction)
min_future_frames: 1    # and at least one frame of future
anchor_stride: 10       # one anchor row per vehicle per second: neighbouring 0.1 s rows are near-duplicates; ~140k rows in all at the recorder's defaults
split: [0.7, 0.1, 0.2]  # train/val/test by time within each flow: contiguous blocks of the vehicles in order of entry (datagen/tables.py)
