# @package _global_
# The grey-only recipe of the weights shipped before robust_colour: the paper's model and loss (model/refiner.yaml), trained for
# honest p_out beyond the built-in renderer (issue #12):
# - data: the domain-randomised render distribution (profile `randomised`: projector on and
#   off, dot densities 5-50%, photographs and repetitive textures, exposure, gain, gamma,
#   vignetting, blur, noise, bit depth, thin and slanted structures), the default 120 scenes;
# - each scene matched as rendered and once more after a per-view photometric jitter
#   (kornia.augmentation: gain, gamma, illumination gradient, blur, noise) before matching;
# - the refiner also reads the six domain-free confidence cues of kstereo.matching.cues
#   (texture, normalised intensity for image edges, full-search peak margin, uniqueness, and
#   the share of look-alike neighbours behind / ahead, for window fattening at depth edges).
# The trainer default (trainer/default.yaml) gives 40 epochs.
# Its scenes are rendered and matched at 320x240, a quarter of the pixels of 640x480 (its
# duration: docs/results/implementation_timings.md). The refiner reads disparity
# differences, never absolute values, and trains on 96x96 crops, so the smaller camera (focal
# length and range scaled with the width, disparities 10-70 px) teaches the same task.
# Evaluation stays at 640x480.
data:
  profile: randomised
  height: 240
  width: 320
  max_disparity: 80
  cues: true
  variants: 2
model:
  model:
    cue_channels: 6
