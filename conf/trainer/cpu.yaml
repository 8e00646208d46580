# The Lightning Trainer (every key is its argument; cslstm/train.py adds the callbacks and the logger). Sized
# so that training the bundled model on the recorder's default dataset (~110k train rows) takes ~15 min on 2
# CPU cores.
_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
strategy: auto
max_epochs: 16
limit_train_batches: 1.0
limit_val_batches: 1.0
gradient_clip_val: 10.0      # reference
log_every_n_steps: 50
num_sanity_val_steps: 1
enable_progress_bar: true
enable_model_summary: false
