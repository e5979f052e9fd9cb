# @package _global_
# The shipped recipe (experiment/robust.yaml) with the passive colour frames of the same
# rendered scenes training beside the active grey ones (issue 29, item 4): real colour pairs are
# matched as one colour window, and a refiner trained on grey cost volumes alone corrects them
# worse than parabola interpolation does (docs/results/real_scenes.md). The colour frames carry
# the renderer's photographs and pattern textures under ambient light; the photometric jitter
# (gain, gamma, illumination gradient, blur, noise, per view) reaches them as it does the grey.
# Validation stays on the grey frames, comparable with experiment/robust.yaml's curves.
defaults:
  - robust
data:
  modalities: [nir, rgb]
