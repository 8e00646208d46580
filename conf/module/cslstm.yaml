# The LightningModule (cslstm/module.py): Deo & Trivedi's training schedule of the CS-LSTM. cslstm/train.py
# injects the net (conf/model/cslstm.yaml) and the dataset's length unit (length_to_m).
_target_: cslstm.module.CSLSTMModule
_convert_: all
optimizer:                # called by configure_optimizers with the parameters
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001               # Adam (Deo & Trivedi 2018)
  fused: true             # one kernel for all parameters (CPU and GPU)
lr_final: 0.0001          # cosine decay from optimizer.lr to lr_final over max_epochs (project's choice; module.lr_final=${module.optimizer.lr} keeps it constant, as the reference)
max_epochs: ${trainer.max_epochs}
pretrain_epochs: 3        # epochs of MSE before NLL + maneuver cross-entropy (reference: 5 on NGSIM's ~6M rows; our ~110k rows take more epochs per phase, see trainer.max_epochs)
mean_loss: mse            # after pre-training, the means are fitted by: mse (project default: squared error; sigma and rho by the NLL around the held means) | nll (the reference: the Gaussian NLL, which down-weights the rare hard-braking samples that dominate the RMSE)
# class weights of the maneuver heads' cross-entropy (project's choice; null: the reference's plain CE).
# null | balanced (n / (k n_c) over the training split: lane changes are 1-2 % of the samples) | one weight per class
lat_class_weights: null   # [w_keep, w_left, w_right]
lon_class_weights: null   # [w_normal, w_braking]
beta_nll: 0.0             # 0: the reference's NLL | > 0: beta-NLL (Seitzer et al. 2022; cslstm/model.py masked_nll)
horizons_s: ${horizons_s}             # validation RMSE horizons, s
frame_rate_hz: ${data.frame_rate_hz}
