# The CS-LSTM nn.Module (cslstm/model.py; Deo & Trivedi 2018, the paper's Future State Prediction) and its
# sizes, as in the reference code. What the data fixes (grid, history/future lengths, sigma_min, the train
# split's normalisation) cslstm/train.py passes to instantiate; the LightningModule (conf/module/cslstm.yaml)
# gets the net injected.
_target_: cslstm.model.CSLSTM
input_embedding_size: 32
encoder_size: 64
decoder_size: 128
soc_conv_depth: 64
conv_3x1_depth: 16
dyn_embedding_size: 32
num_lat_classes: 3     # keep, left, right
num_lon_classes: 2     # normal, braking
rho_max: 0.99          # |rho| bound of the bivariate Gaussian (keeps the NLL finite)
# Project's choice: decode deviations from the constant-velocity extrapolation of the target's own
# history instead of whole displacements (see cslstm/model.py); false = the reference's output.
residual_cv: true
# Project's choice: the encoder also sees each history step's displacement (cslstm/model.py); false = the
# reference's positions-only input.
velocity_input: true
# Project's choice: the encoder also sees a 0/1 flag per history point, observed or padded (partial
# histories, cslstm/model.py); false = no flag (the padding alone).
history_mask: true
