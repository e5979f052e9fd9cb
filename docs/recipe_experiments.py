"""Variants of the shipped recipe at one reduced budget: the adaptive scheme (the paper's
supplementary figure), cached against online jitter, and the refiner's widths.

Trains each variant, then writes their learning curves and a results table (validation
scenes, and the rendered ``active`` / ``passive`` test splits and Motorcycle, which no
training touches) to ``docs/results/recipe_experiments/``:

    python docs/recipe_experiments.py --runs runs/recipe --epochs 20 --samples 256

- ``robust``: the recipe as shipped (burn-in with a common sigma_0, transition from e_t to
  e_f, the fading reward, jitter cached, the Table 2 widths);
- ``adaptive_fixed_sigma``: sigma_in and sigma_out at their final values from the start;
- ``adaptive_printed_reward``: the reward factor as printed, ramp(e), growing;
- ``adaptive_no_reward``: no reward;
- ``online_jitter``: every crop matched on the fly after a fresh jitter (``data.jitter=online``);
- ``widths_before_table2``: the refiner's widths before they were matched to Table 2.

A run that is interrupted resumes from its ``last.ckpt``; a finished one is not retrained.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
from pathlib import Path

VARIANTS = {
    "robust": ["+experiment=robust"],
    "adaptive_fixed_sigma": ["+experiment=adaptive_fixed_sigma"],
    "adaptive_printed_reward": ["+experiment=adaptive_printed_reward"],
    "adaptive_no_reward": ["+experiment=adaptive_no_reward"],
    "online_jitter": ["+experiment=robust", "data.jitter=online"],
    "widths_before_table2": [
        "+experiment=robust",
        "model.model.regression_channels=[48,32]",
        "model.model.hardswish_channels=[32,24]",
        "model.model.outlier_channels=[40,40,25]",
    ],
}
CURVES = (("val/mae_validated", "validated MAE [px]"), ("val/density", "density"), ("train/loss", "train loss"))


_EPOCH_LINE = re.compile(r"epoch (\d+)/\d+: train loss ([\d.]+), val MAE ([\d.inf]+) px, density ([\d.]+)%")


def _history_from_log(run: Path) -> list[dict[str, float]]:
    """The per-epoch lines of ``run.log`` (a resumed run's CSV logger may not have kept them)."""
    rows: dict[int, dict[str, float]] = {}
    for match in _EPOCH_LINE.finditer((run / "run.log").read_text()):
        epoch, loss, mae, density = match.groups()
        rows[int(epoch)] = {
            "train/loss": float(loss),
            "val/mae_validated": float(mae),
            "val/density": float(density) / 100,
        }
    return [rows[e] for e in sorted(rows)]


def _history(run: Path) -> list[dict[str, float]]:
    """One row per epoch: the epoch's last logged value of each metric."""
    if not (run / "logs" / "metrics.csv").is_file():
        return _history_from_log(run)
    rows: dict[int, dict[str, float]] = {}
    for row in csv.DictReader(open(run / "logs" / "metrics.csv")):
        if not row.get("epoch"):  # a row logged outside an epoch (an interrupted run's last)
            continue
        epoch = rows.setdefault(int(row["epoch"]), {})
        epoch.update({k: float(v) for k, v in row.items() if v not in ("", None) and k != "epoch"})
    return [rows[e] for e in sorted(rows)]


def train(variant: str, run: Path, epochs: int, samples: int) -> None:
    history = _history(run) if (run / "run.log").is_file() else []
    if len(history) >= epochs and (run / "checkpoints" / "last.ckpt").is_file():
        return
    command = [sys.executable, "-m", "kstereo.train", *VARIANTS[variant], f"hydra.run.dir={run}"]
    command += [f"trainer.max_epochs={epochs}", f"data.samples_per_epoch={samples}"]
    if (run / "checkpoints" / "last.ckpt").is_file():
        command.append(f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}")
    subprocess.run(command, check=True)


def plot(histories: dict[str, list[dict[str, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(CURVES), figsize=(5 * len(CURVES), 3.6))
    for axis, (key, label) in zip(axes, CURVES, strict=True):
        for variant, history in histories.items():
            points = [(i, row[key]) for i, row in enumerate(history) if key in row]
            if points:
                axis.plot(*zip(*points, strict=True), label=variant)
        axis.set_xlabel("epoch")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)


def table(histories: dict[str, list[dict[str, float]]], rows: dict[str, dict[str, dict]]) -> list[str]:
    datasets = list(rows)
    head = "| variant | val MAE [px] | val density | " + " | ".join(f"{d} MAE / density / > 1 px" for d in datasets)
    lines = [head + " |", "|" + "---|" * (3 + len(datasets))]
    for variant, history in histories.items():
        last = history[-1]
        cells = [f"{last['val/mae_validated']:.3f}", f"{last['val/density']:.3f}"]
        for dataset in datasets:
            r = rows[dataset][variant]
            cells.append(f"{r['mae_validated']:.3f} / {r['density']:.3f} / {r['gross1_validated']:.3f}")
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", default="runs/recipe", help="one hydra run folder per variant")
    parser.add_argument("--output", default="docs/results/recipe_experiments")
    parser.add_argument("--only", nargs="*", default=None, help="train these variants only, no report")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--samples", type=int, default=256, help="random crops per epoch")
    parser.add_argument("--count", type=int, default=5, help="test scenes per rendered profile")
    args = parser.parse_args()
    runs, output = Path(args.runs), Path(args.output)
    for variant in args.only if args.only is not None else VARIANTS:
        train(variant, runs / variant, args.epochs, args.samples)
    if args.only is not None:
        return
    histories = {v: _history(runs / v) for v in VARIANTS}

    from kstereo.evaluation.domains import domain_matrix
    from kstereo.inference import StereoPipeline

    pipelines = {v: StereoPipeline.from_checkpoint(runs / v / "checkpoints" / "last.ckpt") for v in VARIANTS}
    output.mkdir(parents=True, exist_ok=True)
    domain_matrix(pipelines, output / "evaluation", count=args.count, profiles=("active", "passive"))
    rows = json.loads((output / "evaluation" / "domains.json").read_text())
    plot(histories, output / "learning_curves.png")
    lines = [
        "# Variants of the shipped recipe",
        "",
        f"Each variant of `+experiment=robust` trained {args.epochs} epochs of {args.samples} crops "
        f"(`python docs/recipe_experiments.py --epochs {args.epochs} --samples {args.samples}`), last epoch, "
        f"uncalibrated p_out. Validation: the run's own validation scenes; then {args.count} test scenes per "
        "rendered profile at 640x480 and Motorcycle (MAE x4, full resolution). Validated: p_out <= 0.05.",
        "",
        *table(histories, rows),
        "",
        "![learning curves](learning_curves.png)",
    ]
    (output / "recipe_experiments.md").write_text("\n".join(lines) + "\n")
    print(output / "recipe_experiments.md")


if __name__ == "__main__":
    main()
