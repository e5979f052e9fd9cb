"""Train the refiner on your own pairs, then refine with what it made
==================================================================

Put your pairs in the Active-Passive SimStereo layout::

    <root>/training/nirColormanaged/<scene>_<n>_left.png   and  ..._right.png
    <root>/training/pfmDisp/<scene>_<n>_left.pfm            (float disparity, inf = unknown)
    <root>/validation/...                                    (same, for validation)

then run ``python -m kstereo.train +experiment=apstereo data.root=<root>``. This example
writes such a folder from a few rendered scenes (stand-ins for your camera's frames), trains
for one short epoch through the same Hydra entry point, and refines a validation pair with the
weights the run exported (``<root>/run/refiner.pt``; the run's last lines name them and the
``python -m kstereo.refine`` command that uses them).

.. code-block:: bash

    python examples/train_custom_data.py --root my_pairs
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from kstereo.data.render import RenderConfig, write_split


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train the refiner on your own pairs, then refine with what it made")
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
    # its lines end with what the run wrote and the refine command for its weights
    run = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    print(run.stdout)
    code = run.returncode
    if code == 0:
        draw(Path(args.root))
    return code


def draw(root: Path):
    """A validation pair of ``root`` refined with the run's exported weights, its four maps drawn."""
    import matplotlib.pyplot as plt

    from kstereo import StereoPipeline
    from kstereo.core.visualize import draw_result
    from kstereo.inference.pairs import load_pair

    left_path = sorted((root / "validation" / "nirColormanaged").glob("*_left.png"))[0]
    left, right = load_pair(left_path, left_path.with_name(left_path.name.replace("_left", "_right")))
    pipe = StereoPipeline.from_checkpoint(root / "run" / "refiner.pt", max_disparity=40)
    figure, axes = plt.subplots(1, 4, figsize=(13, 2.8))
    draw_result(axes, left, pipe(left, right))
    figure.suptitle("a validation pair, refined with the run's refiner.pt (one short epoch: barely trained)")
    figure.tight_layout()
    return figure


if __name__ == "__main__":
    code = main()
    if code:
        sys.exit(code)
