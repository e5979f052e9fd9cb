# @package _global_
# The same recipe without the outlier branch: sigma = 1 px for every pixel.
defaults:
  - apstereo
model:
  model:
    outlier_branch: false
  sigma_in: 1.0
  sigma_out: 1.0
  sigma_0: 1.0
  reward_weight: 0.0
