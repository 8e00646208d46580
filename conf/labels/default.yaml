# The reference preprocessing's maneuver windows (Deo & Trivedi 2018), in frames: the recorder's labels and
# those of the closed loop's dataset export (conf/evaluate.yaml dataset_out), datagen/labels.py.
_target_: datagen.labels.LabelSpec
lat_window: 40      # frames: a lane change within +-4 s labels the row
lon_past: 30        # frames of past speed
lon_future: 50      # frames of future speed
brake_ratio: 0.8    # braking if future mean speed < 0.8 x past mean speed
