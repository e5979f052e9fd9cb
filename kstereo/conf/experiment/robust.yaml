# @package _global_
# The shipped weights' recipe: the paper's model and loss (model/refiner.yaml), trained for
# honest p_out beyond the built-in renderer (issue #12):
# - data: the domain-randomised render distribution (profile `randomised`: projector on and
#   off, dot densities 5-50%, photographs and repetitive textures, exposure, gain, gamma,
#   vignetting, blur, noise, bit depth, thin and slanted structures), 160 scenes;
# - each scene matched as rendered and once more after a per-view photometric jitter
#   (kornia.augmentation: gain, gamma, illumination gradient, blur, noise) before matching;
# - the refiner also reads the four domain-free confidence cues of kstereo.matching.cues
#   (texture, normalised intensity for image edges, full-search peak margin, uniqueness).
# The trainer default (trainer/default.yaml) gives 40 epochs.
data:
  profile: randomised
  train_scenes: 160
  cues: true
  variants: 2
model:
  model:
    cue_channels: 4
