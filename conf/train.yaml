# python cslstm/train.py [key=value ...]: train CS-LSTM (Deo & Trivedi 2018) on an NGSIM-style dataset
# (docs/training.md), then export the best model as TorchScript (export_path) with its JSON sidecar.
#   data=ngsim data.root=DIR      the reference NGSIM preprocessing's TrainSet/ValSet/TestSet.mat (feet)
#   ckpt_path=last                resume a killed run from checkpoints/last.ckpt (its last epoch)
#   ckpt_overwrite=true           start afresh over the best.ckpt / last.ckpt of an earlier run in ckpt_dir
#   trainer.accelerator=cpu trainer.devices=2 trainer.strategy=ddp    (Lightning's own; gpu: trainer=gpu)
#   module.mean_loss=nll module.pretrain_epochs=5 module.optimizer.lr=...   the training recipe (conf/module/cslstm.yaml)
defaults:
  - data: sumo
  - model: cslstm
  - module: cslstm
  - trainer: cpu
  - _self_
  - hydra: default

seed: 42
horizons_s: [1, 2, 3, 4, 5]   # s, RMSE horizons of validation and of the test table
ckpt_dir: checkpoints   # best.ckpt + last.ckpt (git-ignored), written atomically in this folder
ckpt_path: null         # null: train from scratch | last: resume checkpoints/last.ckpt | a .ckpt path
log_dir: logs           # TensorBoard: logs/cslstm/version_N
export_path: checkpoints/cslstm.pt   # TorchScript with its sidecar embedded; a readable copy goes beside it (.json)
export: true
export_only_if_better: true   # an existing export_path is replaced only by a model better than frozen time on validation at every horizon; else the new one goes beside it (<name>.candidate.pt)

# the best checkpoint (lowest val/score, cslstm/module.py) as best.ckpt
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${ckpt_dir}
  filename: best
  monitor: val/score
  mode: min
  save_top_k: 1
  save_last: false        # last.ckpt has its own callback: Lightning's save_last writes it only when the score improves
  save_on_exception: false
  enable_version_counter: false
  auto_insert_metric_name: false
# the last state as last.ckpt (ckpt_path=last), whatever the score: every epoch, or every N optimizer steps
# with last_checkpoint.every_n_epochs=null last_checkpoint.every_n_train_steps=N
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${ckpt_dir}
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  every_n_train_steps: null
  save_last: false
  save_on_exception: false
  enable_version_counter: false
  auto_insert_metric_name: false
ckpt_overwrite: false     # true: a fresh run (no ckpt_path) may replace the best.ckpt / last.ckpt another run left in ckpt_dir
logger:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${log_dir}
  name: cslstm

