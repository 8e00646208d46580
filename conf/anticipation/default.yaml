# Lane-change anticipation's footprint trigger (cslstm/anticipation.py): offline on a dataset
# (cslstm/evaluate.py, cslstm.metrics.anticipation_report) and in the closed loop on what the perception saw
# (controller/evaluate.py, controller/loop/anticipation.py; results: anticipation_*). docs/evaluation.md, Metrics.
footprint_s: 3.0   # s: a predicted path whose center enters the target lane within this horizon triggers
lookback_s: 5.0    # s before the crossing a lane change's samples are taken from
depth_m: 0.0       # m past the lane line the path's center must get: the closed loop's fixed threshold (offline the triggers are compared at matched false-alarm rates instead)
