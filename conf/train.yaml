# python cslstm/train.py [key=value ...]: train CS-LSTM on an NGSIM-style dataset (README, 2.), then export
# the best model as TorchScript (export_path) with its JSON sidecar.
#   data=ngsim data.root=DIR      the reference NGSIM preprocessing's TrainSet/ValSet/TestSet.mat (feet)
#   ckpt_path=last                resume a killed run from checkpoints/last.ckpt
#   trainer.accelerator=cpu trainer.devices=2 trainer.strategy=ddp    (Lightning's own; gpu: trainer=gpu)
defaults:
  - data: sumo
  - model: cslstm
  - trainer: cpu
  - _self_
  - hydra: default

seed: 42
lr: 0.001               # Adam (Deo & Trivedi 2018)
lr_final: 0.0001        # cosine decay from lr to lr_final over trainer.max_epochs (project's choice; lr_final=${lr} keeps it constant, as the reference)
pretrain_epochs: 3      # epochs of MSE before NLL + maneuver cross-entropy (reference: 5 on NGSIM's ~6M rows; our ~110k rows take more epochs per phase, see trainer.max_epochs)
mean_loss: mse          # after pre-training, the means are fitted by: mse (project default: squared error; sigma and rho by the NLL around the held means) | nll (the reference: the Gaussian NLL, which down-weights the rare hard-braking samples that dominate the RMSE)
beta_nll: 0.0           # 0: the reference's NLL | > 0: beta-NLL (Seitzer et al. 2022; cslstm/model.py masked_nll)
horizons_s: [1, 2, 3, 4, 5]
ckpt_dir: checkpoints   # best.ckpt + last.ckpt (git-ignored)
ckpt_path: null         # null: train from scratch | last: resume checkpoints/last.ckpt | a .ckpt path
log_dir: logs           # TensorBoard: logs/cslstm/version_N
export_path: checkpoints/cslstm.pt   # TorchScript; the sidecar goes beside it (.json)
export: true
