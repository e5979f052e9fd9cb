# @package _global_
# A smoke run of seconds: a few small rendered scenes, two short epochs.
data:
  train_scenes: 4
  val_scenes: 1
  height: 120
  width: 160
  max_disparity: 48
  crop: 48
  batch_size: 4
  samples_per_epoch: 16
model:
  # the whole schedule in two epochs
  e_t: 0
  e_f: 1
trainer:
  max_epochs: 2
  log_every_n_steps: 1
