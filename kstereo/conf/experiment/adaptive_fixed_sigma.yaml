# @package _global_
# The adaptive scheme, ablated (the paper's supplementary figure; docs/adaptive_scheme.py):
# sigma_in and sigma_out at their final values from the first step, no burn-in with a common
# sigma_0; the reward keeps its schedule. On the shipped recipe (experiment robust).
defaults:
  - robust
model:
  sigma_0: null
