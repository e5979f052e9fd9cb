# Multi-GPU / multi-node through Lightning's own strategy: `trainer=ddp trainer.devices=4`.
defaults:
  - default
  - _self_
strategy: ddp
devices: 2
