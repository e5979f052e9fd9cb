# @package _global_
# The paper's recipe on the built-in rendered active-stereo data (or data.root=...).
# Values the paper leaves open, as chosen here:
#   sigma_in = 0.25 px  the desired accuracy: inlier errors of a few tenths of a pixel.
#   sigma_out = 8 px    wide enough for integer mismatches of the coarse-to-fine matcher; with
#                       sigma_in it puts the NLL break-even error near 0.66 px.
#   sigma_0 = 1 px      both sigmas start equal, so p_out gets no gradient from the NLL and
#                       the regression trains first (the burn-in of the adaptive scheme).
#   max_residual = 4 px the NLL residual is clipped at r + 1: a raw disparity more than 4 px off
#                       cannot be corrected from V^t (it sees d_raw +- 3), so such pixels train
#                       p_out only. Without the clip, the ~40% of gross mismatches of rendered
#                       scenes (the band without a match at the left border, occlusions,
#                       shadows) drowned the sub-pixel signal: the regression learnt nothing
#                       (delta uncorrelated with the residual after 8 epochs, sigma_0 = 2).
#   e_t = 3, e_f = 15   burn-in 3 epochs, transition to epoch 15, then the plain Bayesian model.
#   lambda = 2          reward of the order of the NLL; fading to 0 by e_f (DESIGN.md).
#   lr 3e-3 -> 1e-4     AdamW with cosine decay over 30 epochs of 512 crops of 96x96 from 120 scenes.
model:
  sigma_in: 0.25
  sigma_out: 8.0
  sigma_0: 1.0
  max_residual: 4.0
  e_t: 3
  e_f: 15
  reward_weight: 2.0
  reward_fading: true
trainer:
  max_epochs: 30
