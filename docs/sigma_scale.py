"""Measure how sigma_in / sigma_out interact with a network's error scale; make the docs figure.

Trains ``examples/stereonet_gwc.py``'s network from the same initial weights on the same
rendered batch under a few loss settings (all clip the residual at 4 px) and records EPE and
p_out per step:

    python docs/sigma_scale.py          # about a minute on one CPU core

Writes ``docs/_static/sigma_scale.png`` and ``docs/_static/sigma_scale.csv``.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import sys
import time
from pathlib import Path

import torch
from torch import nn

from kstereo.losses import AdaptiveMixtureLoss, MixtureSigmaNLL

ROOT = Path(__file__).resolve().parent.parent
STATIC = ROOT / "docs" / "_static"


def load_example():
    spec = importlib.util.spec_from_file_location("stereonet_gwc", ROOT / "examples" / "stereonet_gwc.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["stereonet_gwc"] = module
    spec.loader.exec_module(module)
    return module


class FixedSigmas(nn.Module):
    """A fixed-sigma MixtureSigmaNLL with the objective's call signature; ``probabilities``
    feeds it ``sigmoid(logit)`` as before ``from_logits`` existed."""

    def __init__(self, sigma_in: float, sigma_out: float, probabilities: bool, **kwargs) -> None:
        super().__init__()
        self.probabilities = probabilities
        self.nll = MixtureSigmaNLL(sigma_in, sigma_out, from_logits=not probabilities, **kwargs)

    def forward(self, prediction, logits, target, epoch, mask=None):
        nll = self.nll(prediction, torch.sigmoid(logits) if self.probabilities else logits, target, mask)
        return {"loss": nll, "nll": nll}


def robust_scale(net, batch) -> float:
    """1.4826 x the median absolute error of the untrained network: its error scale."""
    with torch.no_grad():
        disparity, _, _ = net(batch["left"], batch["right"])
    return float(1.4826 * (disparity - batch["disparity"]).abs()[batch["valid"]].median())


def settings(scale: float) -> dict[str, nn.Module]:
    def scheduled(tail: str) -> nn.Module:
        return AdaptiveMixtureLoss(
            0.5, 8.0, scale, 0.2, 0.8, 0.5, max_residual=4.0, residual_tail=tail, from_logits=True
        )

    return {
        "fixed 1 / 8, p_out input": FixedSigmas(1.0, 8.0, True, max_residual=4.0),
        "fixed 1 / 8, logits": FixedSigmas(1.0, 8.0, False, max_residual=4.0),
        "fixed 0.25 / 8, logits": FixedSigmas(0.25, 8.0, False, max_residual=4.0),
        f"scheduled {scale:.1f} -> 0.5 / 8 + reward, clip": scheduled("clip"),
        f"scheduled {scale:.1f} -> 0.5 / 8 + reward, linear tail": scheduled("linear"),
    }


def run(steps: int) -> tuple[dict[str, list[dict]], float]:
    example = load_example()
    torch.manual_seed(0)
    batch = example.rendered_batch(range(2), 64, 96, 24)
    initial = example.StereoNetGwc(24).state_dict()
    net = example.StereoNetGwc(24)
    net.load_state_dict(initial)
    scale = robust_scale(net, batch)
    results = {}
    for name, objective in settings(scale).items():
        torch.manual_seed(0)
        net = example.StereoNetGwc(24)
        net.load_state_dict(initial)
        start = time.perf_counter()
        results[name] = example.train(net, objective, batch, steps, log=None)
        last = results[name][-1]
        print(
            f"{name}: EPE {last['epe']:.2f} px, mean p_out {last['p_out']:.3f}, "
            f"p_out of pixels within 1 px {last['p_out_of_good']:.3f} ({time.perf_counter() - start:.0f} s)"
        )
    return results, scale


def save(results: dict[str, list[dict]], scale: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.8))
    for name, history in results.items():
        steps = [h["step"] for h in history]
        for ax, key in zip(axes, ("epe", "p_out", "p_out_of_good"), strict=True):
            ax.plot(steps, [h[key] for h in history], label=name)
    titles = ("EPE on valid pixels (px)", "mean p_out", "mean p_out of pixels within 1 px")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False, title="sigma_in / sigma_out")
    fig.suptitle(f"StereoNet-like network, group-wise ZNCC; untrained error scale {scale:.1f} px", fontsize=10)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(STATIC / "sigma_scale.png", dpi=110)
    with open(STATIC / "sigma_scale.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["setting", "step", "loss", "epe", "p_out", "p_out_of_good"])
        for name, history in results.items():
            for h in history:
                writer.writerow([name, h["step"], f"{h['loss']:.5f}", f"{h['epe']:.5f}", f"{h['p_out']:.5f}",
                                 f"{h['p_out_of_good']:.5f}"])  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    args = parser.parse_args(argv)
    results, scale = run(args.steps)
    save(results, scale)


if __name__ == "__main__":
    main()
