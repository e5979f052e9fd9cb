# @package _global_
# The ablation of the shipped recipe: the same data, jitter and cue inputs (experiment robust),
# without the outlier branch; sigma = 1 px for every pixel and no reward, as
# experiment=ablation_no_outlier does for the paper's recipe.
defaults:
  - robust
model:
  model:
    outlier_branch: false
  sigma_in: 1.0
  sigma_out: 1.0
  reward_weight: 0.0
  # The paper's plain Gaussian: no residual clip (model/refiner.yaml clips at r + 1, which
  # makes the loss a truncated, robust one that the paper's ablation does not have).
  max_residual: null
