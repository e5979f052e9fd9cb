# @package _global_
# Self-supervised adaptation (python -m kstereo.adapt; composed by conf/adapt.yaml, not by train.yaml).
# Fixed before any adapted refiner was scored on labelled scenes (docs/results/adaptation/rule.md).
seed: 0
threads: null            # torch threads; null: torch's default
adapt:
  checkpoint: null       # the weights to adapt; null: the shipped ones
  grey: false            # match colour pairs as grey (as refine --grey)
  train: [regression]    # parameter prefixes adapted: the regression after the shared layers (p_out untouched)
  lr: 2.0e-3
  max_p_out: 0.5         # the photometric term counts pixels with p_out (before adapting) at most this
  window: 7              # the photometric ZNCC window
  symmetric: false       # sample the right view alone (both views by the same fraction: measured no better)
  interpolation: lanczos # Lanczos-3: the least biased sub-pixel optimum on band-limited textures (tests/losses)
  pull_weight: 1.0e-3    # L2-SP toward the starting weights: weight ...
  pull_scale: 0.1        # ... and scale s (a Gaussian prior N(w0, s^2) on every adapted weight)
data:
  rows: 48               # rows of a training band (full width)
  bands: 2               # bands per step, from one pair
  steps: 30              # steps per epoch
trainer:
  max_epochs: 8
  accelerator: cpu
  devices: 1
  log_every_n_steps: 5
  gradient_clip_val: 1.0
  enable_progress_bar: true   # drawn on a terminal only; otherwise one line per epoch on stderr
