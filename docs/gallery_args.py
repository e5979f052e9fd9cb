"""The examples' command-line arguments when the documentation is built (sphinx-gallery).

Each example runs at a size that draws the same figure in a few seconds, and writes its
files under ``docs/_build/gallery_outputs/<example>/`` rather than beside the sources.
"""

from __future__ import annotations

from pathlib import Path

OUTPUTS = Path(__file__).resolve().parent / "_build" / "gallery_outputs"

#: Per example (file stem): its arguments, ``{out}`` standing for its output folder.
ARGUMENTS = {
    "drop_in_layers": ["--steps", "8", "--size", "48", "64"],
    "point_cloud": ["--output", "{out}", "--size", "180", "240"],
    "refine_pair": ["--output", "{out}"],
    "stereonet_gwc": ["--steps", "30", "--size", "48", "64", "--scenes", "2"],
    "train_custom_data": ["--root", "{out}", "--scenes", "2"],
}


def reset_argv(gallery_conf, script_vars) -> list[str]:
    """``sys.argv[1:]`` for the example ``script_vars["src_file"]``."""
    name = Path(script_vars["src_file"]).stem
    out = OUTPUTS / name
    return [arg.replace("{out}", str(out)) for arg in ARGUMENTS.get(name, [])]
