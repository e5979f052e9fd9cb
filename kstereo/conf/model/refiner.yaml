# RefinerModule: the network widths (model.net.*) and the loss / schedule settings.
_target_: kstereo.training.RefinerModule
model:
  radius: ${data.radius}
  outlier_branch: true
  stem_channels: 24
  context_channels: 8
  context_windows: [2, 4, 8, 16]
  regression_channels: [48, 32]
  hardswish_channels: [32, 24]
  outlier_channels: [40, 40, 25]
  variational_regression: 1
  variational_outlier: 2
  dropout: 0.1
  prior_std: 1.0
sigma_in: 0.25
sigma_out: 8.0
sigma_0: 1.0
max_residual: 4.0
e_t: 3
e_f: 15
reward_weight: 2.0
reward_fading: true
lr: 3.0e-3
lr_min: 1.0e-4
weight_decay: 0.0
pixels_per_epoch: ${eval:'${data.samples_per_epoch} * ${data.crop} ** 2'}
threshold: 0.05
