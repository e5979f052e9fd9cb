"""kstereo's layers inside a small network of your own, on learned features
========================================================================

A two-layer feature extractor feeds ``ZNCCCostVolume``; the argmax and ``CostVolumeTruncate``
give ``d_raw``, ``V^t`` and ``chi``; ``FastContextAggregation`` and ``SeparableOutlierHead``
refine and score. It trains for a few steps on a rendered scene with the mixture-sigma NLL and
draws the loss, the ground truth, the network's disparity and its ``p_out``.

.. code-block:: bash

    python examples/drop_in_layers.py --steps 20
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from kstereo.data.render import RenderConfig, render_scene
from kstereo.layers import CostVolumeTruncate, FastContextAggregation, SeparableOutlierHead
from kstereo.losses import MixtureSigmaNLL
from kstereo.matching import ZNCCCostVolume


class TinyStereoNet(nn.Module):
    def __init__(self, max_disparity: int, radius: int = 2) -> None:
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(1, 8, 3, padding=1), nn.LeakyReLU(0.1), nn.Conv2d(8, 8, 3, padding=1))
        self.volume = ZNCCCostVolume(max_disparity, window=5)
        self.truncate = CostVolumeTruncate(radius)
        taps = 2 * radius + 1
        self.context = FastContextAggregation(2 * taps, level_channels=4, windows=(2, 4))
        self.delta = nn.Conv2d(self.context.out_channels, 1, 1)
        self.to25 = nn.Conv2d(self.context.out_channels, 25, 1)
        self.outlier = SeparableOutlierHead(25)

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        volume = self.volume(self.features(left), self.features(right))
        d_raw = volume.argmax(1, keepdim=True).float()
        v_t, chi = self.truncate(volume, d_raw)
        ctx = self.context(torch.cat([v_t, chi], 1))
        return d_raw + self.delta(ctx), self.outlier(torch.relu(self.to25(ctx)))


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(
        description="kstereo's layers inside a small network of your own, on learned features"
    )
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--size", type=int, nargs=2, default=(64, 96), metavar=("H", "W"))
    args = parser.parse_args(argv)
    h, w = args.size
    cfg = RenderConfig(height=h, width=w, focal=w * 0.9, min_disparity=4, max_disparity=20, supersample=1)
    scene = render_scene(0, cfg)
    left, right, gt = scene["left"][None], scene["right"][None], scene["disparity"][None]
    net = TinyStereoNet(max_disparity=24)
    loss_fn = MixtureSigmaNLL(sigma_in=0.5, sigma_out=6.0)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for step in range(args.steps):
        disparity, p_out = net(left, right)
        loss = loss_fn(disparity, p_out, gt)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if step % 5 == 0 or step == args.steps - 1:
            print(f"step {step:3d}  loss {loss.item():.3f}  mean p_out {p_out.mean().item():.3f}")
    draw(losses, gt, disparity.detach(), p_out.detach())
    return float(loss)


def draw(losses: list[float], gt: torch.Tensor, disparity: torch.Tensor, p_out: torch.Tensor):
    """The loss per step, then the ground truth, the last step's disparity and its ``p_out``."""
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 4, figsize=(13, 2.8))
    axes[0].plot(losses)
    axes[0].set(xlabel="step", ylabel="mixture-sigma NLL", title="training loss")
    top = float(gt[torch.isfinite(gt)].max())
    for ax, values, title, cmap, hi in (
        (axes[1], gt, "ground truth", "turbo", top),
        (axes[2], disparity, "disparity", "turbo", top),
        (axes[3], p_out, "p_out", "viridis", 1.0),
    ):
        ax.imshow(values[0, 0].numpy(), cmap=cmap, vmin=0, vmax=hi)
        ax.set_title(title)
        ax.set_axis_off()
    figure.tight_layout()
    return figure


if __name__ == "__main__":
    main()
