# @package _global_
# The paper's recipe on the built-in rendered active-stereo data (or data.root=...). The model
# defaults (model/refiner.yaml, with the reasons for each value) and the data defaults
# (data/rendered.yaml: 512 crops of 96x96 per epoch from 120 scenes) are that recipe; only the
# length of the run differs.
trainer:
  # The cosine learning-rate decay (3e-3 -> 1e-4) spans these epochs; e_f = 15 leaves the last
  # half to the plain Bayesian model.
  max_epochs: 30
