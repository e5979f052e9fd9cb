# `python -m kstereo.adapt ROOT --output DIR`: self-supervised adaptation of the refiner to unlabelled
# pairs (kstereo.adaptation). The settings live in experiment/adapt.yaml; override any of them on the
# command line (`python -m kstereo.adapt ROOT --output DIR trainer.max_epochs=4 adapt.lr=1e-3`).
defaults:
  - experiment: adapt
  - _self_
