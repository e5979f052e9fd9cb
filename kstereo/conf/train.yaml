# Main training config: `python -m kstereo.train +experiment=apstereo`.
# No `experiment` entry here: `+experiment=...` appends one.
defaults:
  - model: refiner
  - data: rendered
  - trainer: default
  - _self_

seed: 0
# Stochastic weight averaging: the weights after every optimiser step from this (zero-based)
# epoch on are averaged, and the average is what validates, is checkpointed and ends the run
# (kstereo.training.callbacks.TailWeightAveraging). null: the last step's weights.
average_weights_from: null
# Resume from a checkpoint (`ckpt_path=.../last.ckpt`); the schedule state comes with it.
ckpt_path: null
run_dir: ${hydra:runtime.output_dir}

hydra:
  job:
    # Hydra names its log file after the job: <run_dir>/run.log, where the per-epoch lines go too.
    name: run
