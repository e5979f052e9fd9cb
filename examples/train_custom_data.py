"""Train the refiner on your own pairs: put them in the Active-Passive SimStereo layout.

    <root>/training/nirColormanaged/<scene>_<n>_left.png   and  ..._right.png
    <root>/training/pfmDisp/<scene>_<n>_left.pfm            (float disparity, inf = unknown)
    <root>/validation/...                                    (same, for validation)

then run ``python -m kstereo.train +experiment=apstereo data.root=<root>``. This example
writes such a folder from a few rendered scenes (stand-ins for your camera's frames) and
trains for one short epoch through the same Hydra entry point.

    python examples/train_custom_data.py --root my_pairs
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from kstereo.data.render import RenderConfig, write_split


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default="my_pairs")
    parser.add_argument("--scenes", type=int, default=3)
    args = parser.parse_args(argv)
    cfg = RenderConfig(height=96, width=128, focal=116.0, min_disparity=4, max_disparity=30, supersample=1)
    write_split(args.root, args.scenes, "training", config=cfg, progress=False)
    write_split(args.root, 1, "validation", config=cfg, progress=False)
    command = [
        sys.executable,
        "-m",
        "kstereo.train",
        "+experiment=quick",
        f"data.root={args.root}",
        f"data.cache_dir={args.root}/.cache",
        "data.height=96",
        "data.width=128",
        "data.max_disparity=40",
        "trainer.max_epochs=1",
        f"hydra.run.dir={args.root}/run",
    ]
    print(" ".join(command))
    return subprocess.call(command)


if __name__ == "__main__":
    sys.exit(main())
