"""``python -m kstereo.adapt ROOT --output DIR``: adapt the refiner to your own camera, without labels.

    python -m kstereo.adapt captures/ --output adapted/                 # a folder of scene folders
    python -m kstereo.adapt left_dir/ right_dir/ --max-disparity 96 --output adapted/
    python -m kstereo.adapt --pairs pairs.txt --max-disparity 96 --output adapted/
    python -m kstereo.adapt --recording room.db3 --max-disparity 64 --output adapted/
    python -m kstereo.adapt captures/ --output adapted/ trainer.max_epochs=4 adapt.lr=1e-3   # Hydra overrides

Writes ``DIR/refiner.pt`` (for ``refine --checkpoint`` and ``evaluate --checkpoint``),
``DIR/report.md`` (self-supervised figures before and after, learning curves),
``DIR/learning_curves.png`` and ``DIR/summary.json``; ``DIR/checkpoints/last.ckpt`` lets an
interrupted run resume (run the same command again). See ``docs/adapting.rst``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

__all__ = ["main", "parse"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m kstereo.adapt",
        description="Self-supervised adaptation of the refiner to unlabelled pairs (no ground truth).",
    )
    parser.add_argument(
        "inputs",
        nargs="*",
        help="ROOT (a folder of scene folders: left.png, right.png, the range from meta.json or calib.txt ndisp), "
        "or LEFT_DIR RIGHT_DIR (same-named images); then Hydra overrides KEY=VALUE (conf/experiment/adapt.yaml)",
    )
    parser.add_argument("--output", required=True, help="the run folder (an existing run there is resumed)")
    parser.add_argument("--pairs", help="a list file: LEFT RIGHT [NAME] per line")
    parser.add_argument("--recording", help="a RealSense recording (.db3/.bag): its IR pairs")
    parser.add_argument("--every", type=int, default=1, help="recording: every N-th frame (default 1)")
    parser.add_argument("--limit", type=int, default=None, help="recording: at most this many frames")
    parser.add_argument(
        "--max-disparity",
        type=int,
        default=None,
        help="search range; default: each scene folder's ndisp (ROOT), else 160",
    )
    parser.add_argument("--checkpoint", default=None, help="weights to adapt (default: the shipped ones)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--fresh", action="store_true", help="start over instead of resuming DIR's checkpoint")
    return parser


def parse(argv: list[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    """The arguments and the Hydra overrides (the ``KEY=VALUE`` inputs).

    Example:
        >>> args, overrides = parse(["scenes/", "--output", "out", "trainer.max_epochs=2"])
        >>> args.inputs, overrides
        (['scenes/'], ['trainer.max_epochs=2'])
    """
    args = _parser().parse_intermixed_args(argv)
    overrides = [item for item in args.inputs if "=" in item]
    args.inputs = [item for item in args.inputs if "=" not in item]
    return args, overrides


def _pairs(args: argparse.Namespace, parser: argparse.ArgumentParser):
    from kstereo.adaptation.data import PairSpec, recording_pairs, scene_pairs
    from kstereo.inference.pairs import folder_pairs, list_pairs

    given = sum([bool(args.inputs), bool(args.pairs), bool(args.recording)])
    if given != 1:
        parser.error("give exactly one of ROOT, LEFT_DIR RIGHT_DIR, --pairs LIST or --recording FILE")
    d_max = args.max_disparity
    if args.recording:
        return recording_pairs(args.recording, d_max or 160, args.every, args.limit)
    if args.pairs:
        triples = list_pairs(Path(args.pairs))
    elif len(args.inputs) == 1:
        return scene_pairs(args.inputs[0], d_max)
    elif len(args.inputs) == 2:
        triples = folder_pairs(Path(args.inputs[0]), Path(args.inputs[1]))
    else:
        parser.error(f"expected ROOT or LEFT_DIR RIGHT_DIR, got {len(args.inputs)} paths")
    return [PairSpec(name, left, right, d_max or 160) for left, right, name in triples]


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args, overrides = parse(argv)
    if args.checkpoint:
        overrides.append(f"adapt.checkpoint={args.checkpoint}")
    if args.threads:
        overrides.append(f"threads={args.threads}")
    command = "python -m kstereo.adapt " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        from kstereo.adaptation.run import adapt, compose_config

        cfg = compose_config(overrides)
        pairs = _pairs(args, parser)
        summary = adapt(cfg, pairs, args.output, command, fresh=args.fresh)
    except (ValueError, TypeError, OSError, ImportError) as err:
        from kstereo.training.checkpoint import CheckpointError  # noqa: F401 - a ValueError too

        print(f"kstereo.adapt: {str(err).splitlines()[0] if str(err) else type(err).__name__}", file=sys.stderr)
        return 2
    except Exception as err:
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        if isinstance(err, (HydraException, OmegaConfBaseException)):
            print(f"kstereo.adapt: configuration error: {str(err).splitlines()[0]}", file=sys.stderr)
            return 2
        raise
    from kstereo.core.report_lines import print_written, shell_command

    before, after = summary["before"], summary["after"]
    output = Path(args.output)
    files = {"refiner weights": "refiner.pt", "report": "report.md", "learning curves": "learning_curves.png",
             "figures (json)": "summary.json", "last checkpoint": "checkpoints/last.ckpt"}  # fmt: skip
    notes = {
        "pairs": f"{summary['pairs']} in {summary['seconds']:.0f} s, {summary['epochs']} epochs",
        "photometric": f"{before['photometric']:.4f} -> {after['photometric']:.4f} (validated pixels, lower: better)",
        "density": f"{before['density']:.3f} -> {after['density']:.3f}",
    }
    weights = (output / "refiner.pt").resolve()
    commands = [
        shell_command("python", "-m", "kstereo.refine", "LEFT", "RIGHT", "--checkpoint", weights, "--output", "result"),
        shell_command(
            "python",
            "-m",
            "kstereo.evaluate",
            "--dataset",
            "real",
            "--root",
            "SCENES",
            "--checkpoint",
            f"adapted={weights}",
            "--output",
            "eval",
        ),  # fmt: skip
    ]
    print_written("kstereo.adapt", output, files, notes, commands)
    return 0


if __name__ == "__main__":
    sys.exit(main())
