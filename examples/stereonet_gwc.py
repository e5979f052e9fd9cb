"""kstereo's layers in a StereoNet-like network, trained in a plain PyTorch loop
=============================================================================

The architecture is StereoNet's (Khamis et al., 2018) at a toy size, with GwcNet's group-wise
correlation as its cost volume:

- a Siamese tower of stride-2 convolutions down to 1/4 resolution;
- ``ZNCCCostVolume(groups=G)``: a group-wise ZNCC volume ``(B, G, D, h, w)``;
- a stack of 3-D convolutions that filters it to one cost per disparity, soft-argmax;
- bilinear upsampling and a refinement on the left image and the coarse disparity, whose
  features go through ``FastContextAggregation`` to a residual and, through
  ``SeparableOutlierHead(return_logits=True)``, to an outlier logit;
- ``AdaptiveMixtureLoss(from_logits=True, residual_tail="linear")``: the mixture-sigma NLL with
  its sigma schedule and inlier reward, driven by a fractional epoch (``step / steps``).

Data: scenes from kstereo's active-stereo renderer. The figure shows the end-point error and
the mean ``p_out`` per step, then the first scene's truth, prediction and ``p_out``.

.. code-block:: bash

    python examples/stereonet_gwc.py --steps 200
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.data.render import RenderConfig, render_scene
from kstereo.layers import FastContextAggregation, SeparableOutlierHead
from kstereo.losses import AdaptiveMixtureLoss
from kstereo.matching import ZNCCCostVolume

SCALE = 4  # the tower's downsampling


def conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, dilation, dilation), nn.LeakyReLU(0.2))


class StereoNetGwc(nn.Module):
    """StereoNet-like: tower, group-wise ZNCC, 3-D filtering, soft-argmax, refinement with an outlier logit.

    Args:
        max_disparity: largest full-resolution disparity (px); the volume spans ``0..max/4``.
        channels: tower channels.
        groups: correlation groups (divides ``channels``).
    """

    def __init__(self, max_disparity: int = 24, channels: int = 16, groups: int = 4) -> None:
        super().__init__()
        self.tower = nn.Sequential(
            conv(1, channels, 2), conv(channels, channels, 2), nn.Conv2d(channels, channels, 3, 1, 1)
        )
        self.volume = ZNCCCostVolume(max_disparity // SCALE, window=3, groups=groups)
        self.filter = nn.Sequential(
            nn.Conv3d(groups, 8, 3, padding=1), nn.LeakyReLU(0.2), nn.Conv3d(8, 1, 3, padding=1)
        )
        self.refine = nn.Sequential(conv(2, 16), conv(16, 16, dilation=2), conv(16, 16, dilation=4))
        self.context = FastContextAggregation(16, level_channels=4, windows=(2, 4, 8), kernel_size=1)
        self.delta = nn.Conv2d(self.context.out_channels, 1, 1)
        self.to25 = nn.Sequential(nn.Conv2d(self.context.out_channels, 25, 1), nn.LeakyReLU(0.1))
        self.head = SeparableOutlierHead(25, return_logits=True)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(disparity, outlier_logit, coarse_disparity)``, all ``(B, 1, H, W)`` at full resolution."""
        volume = self.volume(self.tower(left), self.tower(right))  # (B, G, D, h, w)
        cost = self.filter(volume)[:, 0]  # (B, D, h, w)
        levels = torch.arange(cost.shape[1], device=cost.device, dtype=cost.dtype).view(1, -1, 1, 1)
        coarse = (cost.softmax(1) * levels).sum(1, keepdim=True) * SCALE
        coarse = F.interpolate(coarse, size=left.shape[-2:], mode="bilinear", align_corners=False)
        features = self.context(self.refine(torch.cat([left, coarse / SCALE], 1)))
        return coarse + self.delta(features), self.head(self.to25(features)), coarse


def rendered_batch(seeds: range, height: int, width: int, max_disparity: int) -> dict[str, torch.Tensor]:
    cfg = RenderConfig(
        height=height, width=width, focal=width * 0.9, min_disparity=2, max_disparity=max_disparity - 4, supersample=1
    )
    scenes = [render_scene(seed, cfg) for seed in seeds]
    batch = {key: torch.stack([s[key] for s in scenes]) for key in ("left", "right", "disparity", "occlusion")}
    batch["valid"] = torch.isfinite(batch["disparity"]) & (batch["occlusion"] < 0.5)
    return batch


def train(
    net: StereoNetGwc, objective: nn.Module, batch: dict[str, torch.Tensor], steps: int, lr: float = 2e-3, log=print
) -> list[dict[str, float]]:
    """Adam on one batch for ``steps`` steps; the objective's epoch runs from 0 to 1 over them."""
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    history = []
    for step in range(steps):
        disparity, logits, _ = net(batch["left"], batch["right"])
        terms = objective(disparity, logits, batch["disparity"], epoch=step / steps, mask=batch["valid"])
        optimizer.zero_grad()
        terms["loss"].backward()
        optimizer.step()
        with torch.no_grad():
            error = (disparity - batch["disparity"]).abs()[batch["valid"]]
            p_out = torch.sigmoid(logits)[batch["valid"]]
        history.append(
            {
                "step": step,
                "loss": float(terms["loss"].detach()),
                "epe": float(error.mean()),
                "p_out": float(p_out.mean()),
                "p_out_of_good": float(p_out[error < 1].mean()) if (error < 1).any() else float("nan"),
            }
        )
        if log and (step % 10 == 0 or step == steps - 1):
            h = history[-1]
            log(f"step {step:4d}  loss {h['loss']:7.3f}  EPE {h['epe']:6.3f} px  mean p_out {h['p_out']:.3f}")
    return history


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description="kstereo's layers in a StereoNet-like network, trained in a plain PyTorch loop"
    )
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, nargs=2, default=(64, 96), metavar=("H", "W"))
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--max-disparity", type=int, default=24)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    batch = rendered_batch(range(args.scenes), *args.size, args.max_disparity)
    net = StereoNetGwc(args.max_disparity)
    objective = AdaptiveMixtureLoss(
        sigma_in=0.5, sigma_out=8.0, sigma_0=2.0, e_t=0.2, e_f=0.8, reward_weight=0.5,
        max_residual=4.0, residual_tail="linear", from_logits=True,
    )  # fmt: skip
    start = time.perf_counter()
    history = train(net, objective, batch, args.steps)
    print(f"{args.steps} steps in {time.perf_counter() - start:.1f} s")
    with torch.no_grad():
        disparity, logits, _ = net(batch["left"][:1], batch["right"][:1])
    draw(history, batch["disparity"][0, 0], disparity[0, 0], torch.sigmoid(logits)[0, 0])
    return {"first_epe": history[0]["epe"], **history[-1]}


def draw(history: list[dict[str, float]], truth: torch.Tensor, disparity: torch.Tensor, p_out: torch.Tensor):
    """EPE and mean ``p_out`` against the step, then the truth, the prediction and ``p_out``."""
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 4, figsize=(13, 2.8))
    steps = [h["step"] for h in history]
    axes[0].plot(steps, [h["epe"] for h in history], label="EPE [px]")
    axes[0].plot(steps, [h["p_out"] for h in history], label="mean p_out")
    axes[0].set(xlabel="step", title="training")
    axes[0].legend()
    top = float(truth[torch.isfinite(truth)].max())
    for ax, values, title, cmap, hi in (
        (axes[1], truth, "ground truth", "turbo", top),
        (axes[2], disparity, "disparity", "turbo", top),
        (axes[3], p_out, "p_out", "viridis", 1.0),
    ):
        ax.imshow(values.numpy(), cmap=cmap, vmin=0, vmax=hi)
        ax.set_title(title)
        ax.set_axis_off()
    figure.tight_layout()
    return figure


if __name__ == "__main__":
    main()
