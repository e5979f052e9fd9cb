# @package _global_
# The paper's recipe without the outlier branch: sigma = sigma_in = 1 px for every pixel (the
# default sigma_0 is 1 px too, so the schedule is flat).
defaults:
  - apstereo
model:
  model:
    outlier_branch: false
  sigma_in: 1.0
  # Without the outlier branch the module uses neither sigma_out nor the reward; set here so the
  # saved hyper-parameters say so.
  sigma_out: 1.0
  reward_weight: 0.0
  # The paper's plain Gaussian: no residual clip (model/refiner.yaml clips at r + 1, which
  # makes the loss a truncated, robust one that the paper's ablation does not have).
  max_residual: null
