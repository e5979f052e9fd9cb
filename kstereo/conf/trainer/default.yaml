_target_: lightning.Trainer
accelerator: auto
devices: 1
max_epochs: 40
log_every_n_steps: 10
gradient_clip_val: 1.0
reload_dataloaders_every_n_epochs: 1   # fresh random crops each epoch
deterministic: false
enable_progress_bar: true             # drawn on a terminal only; otherwise one line per epoch on stderr
enable_model_summary: false           # the run logs the refiner's parameters and multiply-adds a pixel instead
