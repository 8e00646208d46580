# python cslstm/train.py [key=value ...]: train CS-LSTM (Deo & Trivedi 2018) on an NGSIM-style dataset
# (docs/training.md), then export the best model as TorchScript (export_path) with its JSON sidecar.
#   data=ngsim data.root=DIR      the reference NGSIM preprocessing's TrainSet/ValSet/TestSet.mat (feet)
#   ckpt_path=last                resume a killed run from checkpoints/last.ckpt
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
ckpt_dir: checkpoints   # best.ckpt + last.ckpt (git-ignored)
ckpt_path: null         # null: train from scratch | last: resume checkpoints/last.ckpt | a .ckpt path
log_dir: logs           # TensorBoard: logs/cslstm/version_N
export_path: checkpoints/cslstm.pt   # TorchScript with its sidecar embedded; a readable copy goes beside it (.json)
export: true
export_only_if_better: true   # an existing export_path is replaced only by a model better than frozen time on validation at every horizon; else the new one goes beside it (<name>.candidate.pt)

# the best checkpoint (lowest val/score, cslstm/module.py) as best.ckpt and the last as last.ckpt (ckpt_path=last)
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${ckpt_dir}
  filename: best
  monitor: val/score
  mode: min
  save_top_k: 1
  save_last: true
  save_on_exception: false
  enable_version_counter: false
  auto_insert_metric_name: false
logger:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${log_dir}
  name: cslstm

