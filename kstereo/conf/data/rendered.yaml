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
# Render profile of the built-in data (kstereo.data.render.PROFILE_NAMES); `randomised` is the
# domain-randomised training distribution.
profile: active
# Cache the matcher's confidence cues too (for model.model.cue_channels: 4).
cues: false
# Training records per scene: as rendered, then variants - 1 photometrically jittered copies.
variants: 1
seed: ${seed}
