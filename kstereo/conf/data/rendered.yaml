# Built-in rendered data (root: null) or an Active-Passive SimStereo root.
_target_: kstereo.data.datamodule.StereoDataModule
root: null
cache_dir: null
train_scenes: 120
val_scenes: 8
height: 480
width: 640
max_disparity: 160
window: 7
levels: 3
radius: 3
crop: 96
batch_size: 8
samples_per_epoch: 512
val_split: validation
num_workers: 0
seed: ${seed}
