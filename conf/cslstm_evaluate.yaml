# python cslstm/evaluate.py [checkpoint=checkpoints/cslstm.pt] [data=ngsim data.root=DIR] [split=test]
# Test-set RMSE at 1..5 s and NLL of an exported CS-LSTM against frozen time (docs/training.md); writes
# out_dir/metrics.json and the paper's Fig. 3 style plot. The checkpoint's sidecar defines t_h, t_f, d_s;
# the dataset's grid, units and frame rate must match it.
defaults:
  - data: sumo
  - predictor@frozen_time: frozen_time   # the baseline: the closed loop's frozen-time predictor, same function
  - prediction: envelope                 # the closed loop's prediction settings: their risk
  - anticipation: default               # the footprint trigger's horizon and look-back, the closed loop's too
  - _self_
  - hydra: default

checkpoint: checkpoints/cslstm.pt
split: test
horizons_s: [1, 2, 3, 4, 5]
risk: ${prediction.risk}   # the equal-risk margins' exceedance is reported at the closed loop's risk (and at every stored one)
out_dir: results/cslstm
n_plot: 4            # test cases in the Fig. 3 style plot (at the 50/80/95/99 % quantiles of frozen time's 5 s error)
plot: true
unannounced:         # cslstm.metrics.unannounced_braking: braking that nothing in the target's last second announces
  quiet_accel: 0.1   # m/s^2: |acceleration| below this at every frame of the last second
  brake_accel: 1.0   # m/s^2: and a deceleration above this within the horizon

frozen_time:         # offline, the baseline predicts the dataset's future at its frame rate
  horizon: ${data.t_f}
  frame_rate_hz: ${data.frame_rate_hz}
anticipation:        # cslstm.metrics.anticipation_report: how early each trigger announces the lane changes (and conf/anticipation)
  onset_m: 0.05      # m: the lateral motion starts where the center is this far off the old lane's center
  max_keep: 20000    # lane-keeping samples (seeded draw) that give the false-alarm rates
  seed: 0
