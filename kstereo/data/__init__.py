"""Data: PFM/image I/O, the built-in renderer, dataset loaders and the training data module.

The data module (Lightning) is imported on first use, keeping ``import kstereo.data`` light.
"""

from kstereo.data.apstereo import ApStereoDataset
from kstereo.data.io import DataError, read_image, read_pfm, write_image, write_pfm
from kstereo.data.render import PROFILE_NAMES, RenderConfig, profile_pairs, render_scene, write_split

__all__ = [
    "ApStereoDataset",
    "DataError",
    "PROFILE_NAMES",
    "RenderConfig",
    "read_image",
    "profile_pairs",
    "read_pfm",
    "render_scene",
    "write_image",
    "write_pfm",
    "write_split",
]
