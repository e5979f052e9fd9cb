# RefinerModule: the network widths (model.model.*, the keyword arguments of BayesianRefiner)
# and the loss / schedule settings. These defaults are the paper's recipe (experiment=apstereo);
# the paper leaves every value below open: the reasons for each choice sit beside it
# (summarised in docs/open_values.rst).
_target_: kstereo.training.RefinerModule
model:
  radius: ${data.radius}
  outlier_branch: true
  stem_channels: 24
  context_channels: 8
  context_windows: [2, 4, 8, 16]
  # Widths that land on the paper's Table 2 (point + variational extra parameters): with the
  # outlier branch 19,166 + 4,978 (paper 19,180 + 5,081), without 12,777 + 953 (12,824 + 941).
  # The outlier branch narrows to 24 deterministic channels and spends its budget on two
  # variational layers (24 -> 80 -> 25), as variational as the paper's.
  regression_channels: [48, 40]
  hardswish_channels: [32, 28]
  outlier_channels: [24, 80, 25]
  variational_regression: 1
  variational_outlier: 2
  dropout: 0.1
  prior_std: 1.0
  # Extra inputs beside (d_raw, V^t, chi): the first K confidence cues of kstereo.matching.cues
  # (6 is all of them; data.cues: true); 0 is the paper's input set.
  cue_channels: 0
# The desired accuracy: inlier errors of a few tenths of a pixel.
sigma_in: 0.25
# Wide enough for integer mismatches of the coarse-to-fine matcher; with sigma_in it puts the
# NLL break-even error near 0.66 px.
sigma_out: 8.0
# Both sigmas start equal, so p_out gets no gradient from the NLL and the regression trains
# first (the burn-in of the adaptive scheme).
sigma_0: 1.0
# The NLL residual is clipped at r + 1: a raw disparity more than 4 px off cannot be corrected
# from V^t (it sees d_raw +- 3), so such pixels train p_out only. Without the clip, the ~40% of
# gross mismatches of rendered scenes (the band without a match at the left border, occlusions,
# shadows) drowned the sub-pixel signal: the regression learnt nothing (delta uncorrelated with
# the residual after 8 epochs, sigma_0 = 2).
max_residual: 4.0
# Burn-in for 3 epochs, transition up to epoch 15, then the plain Bayesian model.
e_t: 3
e_f: 15
# lambda: a reward of the order of the NLL, fading to 0 by e_f (1 - ramp; `reward_fading: false`
# gives the factor as printed in the paper, which grows instead: see docs/open_values.rst).
reward_weight: 2.0
reward_fading: true
# AdamW with cosine decay to lr_min over trainer.max_epochs.
lr: 3.0e-3
lr_min: 1.0e-4
weight_decay: 0.0
# N of the KL and prior terms: null takes data.samples_per_epoch * data.crop ** 2 from the data
# module when fitting (RefinerModule.setup).
pixels_per_epoch: null
threshold: 0.05
# The rest of the validated metrics' selection (keyword arguments of kstereo.inference.Selection:
# discontinuity_margin, min_peak_margin, min_full_search_margin, full_search_reach); null: the
# library's defaults, the map the pipeline and the refine command give users.
selection: null
