# @package _global_
# experiment/robust_colour.yaml with a folder of real photographs texturing the rendered scenes
# beside scikit-image's (issue 29, item 4: natural textures and materials). The folder is the
# project's real unlabelled pairs, beside the repository; point data.photo_dir at your own:
#   python -m kstereo.train +experiment=robust_photos data.photo_dir=DIR
# Its images are only textures: no disparity of theirs is read. A missing folder is refused before
# any work. The same seeds render the same scenes as robust_colour; only which photograph a photo
# texture shows differs.
defaults:
  - robust_colour
data:
  photo_dir: ../shared/real/unlabelled
