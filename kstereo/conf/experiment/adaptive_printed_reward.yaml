# @package _global_
# The adaptive scheme with the reward factor as printed in the supplementary material, ramp(e),
# which grows from 0 to 1, instead of our fading 1 - ramp(e) (docs/open_values.rst). On the
# shipped recipe (experiment robust).
defaults:
  - robust
model:
  reward_fading: false
