# @package _global_
# The adaptive scheme without the inlier reward (lambda = 0): the sigma schedule alone. On the
# shipped recipe (experiment robust).
defaults:
  - robust
model:
  reward_weight: 0.0
