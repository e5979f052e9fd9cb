"""The reference Bayesian refiner (the paper's Fig. 4, reconstructed from its text).

Inputs ``(d_raw, V^t, chi)``; outputs the refined disparity ``d_raw + delta`` and ``p_out``.

- The raw disparity enters as its difference to a local mean (and to the 3x3 neighbours'
  mean), never as an absolute value: the correction a pixel needs depends on the local
  structure of the map (a spike, a step), not on how far the surface is, and absolute
  disparities would tie the model to the training range.
- Stem (3x3 convolution) -> one :class:`~kstereo.layers.FastContextAggregation`, shared.
- Regression: two 1x1 convolutions with LeakyReLU(0.3) whose output is shared with the
  outlier branch, then 1x1 layers with :class:`~kstereo.layers.LeakyHardswish`, the last
  ones variational, and a final variational 1x1 without activation giving ``delta``.
- Outlier branch: 1x1 convolutions with LeakyReLU(0.1) on the context and the shared
  regression features down to 25 channels (the last ones variational), then
  :class:`~kstereo.layers.SeparableOutlierHead`.
- :class:`~kstereo.layers.MCDropout` after the intermediate layers; variational layers
  only at the end, so a single pass with dropout flattened and variational means gives the
  mean prediction.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from kstereo.core.box import box_mean
from kstereo.core.checks import check_finite_number, check_float_tensor, check_shape
from kstereo.core.modes import eval_mode
from kstereo.layers import (
    FastContextAggregation,
    LeakyHardswish,
    MCDropout,
    SeparableOutlierHead,
    VariationalConv1x1,
)
from kstereo.layers.padding import ReplicateConv2d
from kstereo.models.sampling import mc_mode, stochastic_layers
from kstereo.models.settings import check_widths, evidence_weights

__all__ = ["BayesianRefiner", "RefinerOutput"]


class RefinerOutput(NamedTuple):
    """Refined disparity ``d_raw + delta``, ``p_out`` (zeros without the outlier branch) and ``delta``."""

    disparity: torch.Tensor
    p_out: torch.Tensor
    delta: torch.Tensor


def _conv1x1(cin: int, cout: int) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1)


def _stack(cin: int, widths: tuple, variational: int, activation, dropout: float, prior_std: float) -> list[nn.Module]:
    """1x1 layers of ``widths``, the last ``variational`` of them variational, each followed by
    ``activation()`` and, while deterministic, MC dropout."""
    layers: list[nn.Module] = []
    first_var = len(widths) - variational
    for i, width in enumerate(widths):
        conv = VariationalConv1x1(cin, width, prior_std=prior_std) if i >= first_var else _conv1x1(cin, width)
        layers += [conv, activation()]
        if i < first_var:
            layers.append(MCDropout(dropout))
        cin = width
    return layers


class BayesianRefiner(nn.Module):
    r"""Lightweight Bayesian CNN refining a raw ZNCC disparity and predicting :math:`p_{out}`.

    Args:
        radius: half-width :math:`r` of the truncated volume (inputs have ``2r + 1`` taps).
        outlier_branch: build the outlier branch; without it ``p_out`` is all zeros.
        stem_channels: channels after the stem.
        context_channels: channels of each context level.
        context_windows: pool windows of the context levels.
        regression_channels: widths of the two shared LeakyReLU(0.3) layers.
        hardswish_channels: widths of the LeakyHardswish layers; the last
            ``variational_regression`` of them (and the output layer) are variational.
        outlier_channels: widths of the outlier layers, ending in the head's 25 inputs;
            the last ``variational_outlier`` are variational.
        variational_regression: variational LeakyHardswish layers in the regression.
        variational_outlier: variational layers in the outlier branch.
        dropout: MC-dropout probability of the intermediate layers.
        prior_std: :math:`\sigma_\theta` of the Gaussian prior.
        cue_channels: extra per-pixel inputs beside ``(d_raw, V^t, chi)``: the first
            ``cue_channels`` domain-free confidence cues of :mod:`kstereo.matching.cues` (6 is
            all of them; more channels may be passed, the rest are ignored); 0 is the paper's
            input set.
        p_out_calibration: ``(scale, shift)`` of the outlier head's Platt map on its logit
            (:class:`~kstereo.layers.SeparableOutlierHead`), fitted after training; ``(1, 0)`` is none.
            ``cue_channels + 1`` more weights make it read the evidence too: ``w . (cues, |delta|)``
            is added to the logit (:meth:`p_out_from_logit`), fitted on validation data by
            :func:`~kstereo.training.calibration.fit_p_out_calibration` with ``evidence=True``.

    Shape:
        - d_raw: :math:`(B, 1, H, W)`; cost_volume, support: :math:`(B, 2r+1, H, W)`;
          cues (with ``cue_channels``): :math:`(B, K, H, W)`, :math:`K \ge` ``cue_channels``
        - Output: :class:`RefinerOutput` of three :math:`(B, 1, H, W)` tensors

    Example:
        >>> model = BayesianRefiner(radius=3).eval()
        >>> out = model(torch.full((1, 1, 20, 30), 40.0), torch.rand(1, 7, 20, 30), torch.ones(1, 7, 20, 30))
        >>> out.disparity.shape, bool(((out.p_out >= 0) & (out.p_out <= 1)).all())
        (torch.Size([1, 1, 20, 30]), True)
    """

    def __init__(
        self,
        radius: int = 3,
        outlier_branch: bool = True,
        stem_channels: int = 24,
        context_channels: int = 8,
        context_windows: Sequence[int] = (2, 4, 8, 16),
        regression_channels: Sequence[int] = (48, 40),
        hardswish_channels: Sequence[int] = (32, 28),
        outlier_channels: Sequence[int] = (24, 80, 25),
        variational_regression: int = 1,
        variational_outlier: int = 2,
        dropout: float = 0.1,
        prior_std: float = 1.0,
        cue_channels: int = 0,
        p_out_calibration: Sequence[float] = (1.0, 0.0),
    ) -> None:
        super().__init__()
        check_finite_number(radius, "radius", minimum=1, integer=True)
        check_finite_number(cue_channels, "cue_channels", minimum=0, integer=True)
        regression_channels, hardswish_channels = tuple(regression_channels), tuple(hardswish_channels)
        outlier_channels = tuple(outlier_channels)
        check_widths(regression_channels, hardswish_channels, outlier_channels, variational_regression,
                     variational_outlier, outlier_branch)  # fmt: skip
        self.radius = radius
        self.taps = 2 * radius + 1
        self.has_outlier_branch = outlier_branch
        self.prior_std = float(prior_std)
        self.cue_channels = cue_channels
        in_channels = 2 * self.taps + 2 + cue_channels
        self.stem = nn.Sequential(ReplicateConv2d(in_channels, stem_channels, 3), nn.LeakyReLU(0.3))
        self.context = FastContextAggregation(stem_channels, context_channels, context_windows, kernel_size=1)
        ctx = self.context.out_channels

        shared: list[nn.Module] = []
        cin = ctx
        for width in regression_channels:
            shared += [_conv1x1(cin, width), nn.LeakyReLU(0.3), MCDropout(dropout)]
            cin = width
        self.shared = nn.Sequential(*shared)
        layers = _stack(
            cin, hardswish_channels, variational_regression, lambda: LeakyHardswish(0.1), dropout, prior_std
        )
        layers.append(VariationalConv1x1(hardswish_channels[-1] if hardswish_channels else cin, 1, prior_std=prior_std))
        self.regression = nn.Sequential(*layers)
        with torch.no_grad():  # start from delta = 0: the raw disparity
            self.regression[-1].weight_mu.mul_(0.01)

        if outlier_branch:
            cin = ctx + regression_channels[-1]
            self.outlier = nn.Sequential(
                *_stack(cin, outlier_channels, variational_outlier, lambda: nn.LeakyReLU(0.1), dropout, prior_std)
            )
            self.head = SeparableOutlierHead(25, calibration=tuple(p_out_calibration)[:2])
        else:
            self.outlier = None
            self.head = None
        evidence = evidence_weights(p_out_calibration, cue_channels)
        # a setting, not a weight (the state dict stays the same), but it follows .to()
        self.register_buffer("evidence_weights", torch.tensor(evidence).view(1, -1, 1, 1), persistent=False)

    # -- inputs -------------------------------------------------------------------------------
    def _check_inputs(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ) -> None:
        if self.cue_channels and cues is None:
            raise ValueError(
                f"this refiner takes {self.cue_channels} cue channels beside (d_raw, cost_volume, support): "
                "pass cues= (HierarchicalZNCCMatcher.match_with_cues gives them)"
            )
        if not self.cue_channels and cues is not None:
            raise ValueError("this refiner takes no cues (cue_channels=0): leave cues out")
        if cues is not None:
            check_shape(cues, "cues", ["B", "K", "H", "W"])
            if cues.shape[1] < self.cue_channels:
                raise ValueError(
                    f"this refiner reads the first {self.cue_channels} cue channels, got {cues.shape[1]} "
                    f"(cues of shape {tuple(cues.shape)})"
                )
            if cues.shape[0] != d_raw.shape[0] or cues.shape[-2:] != d_raw.shape[-2:]:
                raise ValueError(f"cues {tuple(cues.shape)} must share B, H and W with d_raw {tuple(d_raw.shape)}")
        check_shape(d_raw, "d_raw", ["B", "1", "H", "W"])
        check_shape(cost_volume, "cost_volume", ["B", str(self.taps), "H", "W"])
        check_shape(support, "support", ["B", str(self.taps), "H", "W"])
        for name, t in (("d_raw", d_raw), ("cost_volume", cost_volume), ("support", support)):
            check_float_tensor(t, name)
        if (
            cost_volume.shape != support.shape
            or d_raw.shape[0] != cost_volume.shape[0]
            or d_raw.shape[-2:] != cost_volume.shape[-2:]
        ):
            raise ValueError(
                f"d_raw {tuple(d_raw.shape)}, cost_volume {tuple(cost_volume.shape)} and support "
                f"{tuple(support.shape)} must share B, H and W"
            )
        weight = self.stem[0].weight
        named = [("d_raw", d_raw), ("cost_volume", cost_volume), ("support", support)]
        for name, t in named + ([("cues", cues)] if cues is not None else []):
            if t.dtype != weight.dtype or t.device != weight.device:
                raise TypeError(
                    f"{name} is {t.dtype} on {t.device}, the model is {weight.dtype} on {weight.device}: "
                    "convert the inputs or the model (.to(dtype / device)) so they agree"
                )

    def structure(self, d_raw: torch.Tensor) -> torch.Tensor:
        """The raw map's local structure: its differences to its 5x5 and 3x3 means (translation invariant in d)."""
        r = self.radius
        local5 = box_mean(F.pad(d_raw, (2, 2, 2, 2), mode="replicate"), 5)
        local3 = box_mean(F.pad(d_raw, (1, 1, 1, 1), mode="replicate"), 3)
        return torch.cat([d_raw - local5, d_raw - local3], 1).clamp(-4 * r, 4 * r) / r

    def input_parts(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, ...]:
        """The network's input channels in order: V^t, chi, :meth:`structure` and the cues."""
        parts = (cost_volume, support, self.structure(d_raw))
        # Cues are only ever appended (kstereo.matching.cues), so the first K are the ones it learnt.
        return parts if cues is None else (*parts, cues[:, : self.cue_channels])

    def features(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Network input: :meth:`input_parts` concatenated."""
        return torch.cat(self.input_parts(d_raw, cost_volume, support, cues), 1)

    def forward(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ) -> RefinerOutput:
        self._check_inputs(d_raw, cost_volume, support, cues)
        context = self.context(self.stem(self.features(d_raw, cost_volume, support, cues)))
        shared = self.shared(context)
        delta = self.regression(shared)
        if self.outlier is not None:
            p_out = self.p_out_from_logit(self.head.logits(self.outlier(torch.cat([context, shared], 1))), delta, cues)
        else:
            p_out = torch.zeros_like(delta)
        return RefinerOutput(d_raw + delta, p_out, delta)

    def p_out_from_logit(self, logit: torch.Tensor, delta: torch.Tensor, cues: torch.Tensor | None) -> torch.Tensor:
        """``p_out`` from the head's calibrated logit: plus the evidence term of a calibration
        that reads the cues and ``|delta|``, then the sigmoid (unless the head returns logits)."""
        if self.evidence_weights.numel():
            parts = [delta.abs()] if cues is None else [cues[:, : self.cue_channels], delta.abs()]
            weights = self.evidence_weights.to(logit.dtype)
            logit = logit + (torch.cat(parts, 1) * weights).sum(1, keepdim=True)
        return logit if self.head.return_logits else torch.sigmoid(logit)

    # -- Bayesian parts --------------------------------------------------------------------------
    def variational_layers(self) -> list[VariationalConv1x1]:
        return [m for m in self.modules() if isinstance(m, VariationalConv1x1)]

    def kl(self) -> torch.Tensor:
        """Sum of the KL terms of every variational layer."""
        return sum((m.kl() for m in self.variational_layers()), torch.zeros(()))

    def prior_l2(self) -> torch.Tensor:
        r"""Negative log of the Gaussian prior on the point weights: :math:`\sum w^2 / (2\sigma_\theta^2)`."""
        total = torch.zeros(())
        for module in self.modules():
            if isinstance(module, (nn.Conv2d,)):
                total = total + module.weight.pow(2).sum()
        return total / (2 * self.prior_std**2)

    def parameter_counts(self) -> dict[str, int]:
        """``point``: every parameter but the variational scales; ``variational_extra``: the scales.

        This follows Table 2 of the paper, where a variational weight counts once in the base
        network (its mean) and once more as "additional variational" (its scale).
        """
        extra = sum(p.numel() for n, p in self.named_parameters() if n.endswith("_rho"))
        total = sum(p.numel() for p in self.parameters())
        return {"point": total - extra, "variational_extra": extra}

    @torch.no_grad()
    def predict(
        self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, cues: torch.Tensor | None = None
    ) -> RefinerOutput:
        """Single-pass prediction: dropout flattened, variational layers at their mean.

        Deterministic whatever the modes: in training, inside :func:`mc_mode` or with a
        variational layer's ``mode`` set to ``"sample"``, the call runs in eval mode with every
        MC flag cleared, and each setting is restored afterwards.

        Shape:
            - d_raw: :math:`(B, 1, H, W)`; cost_volume, support: :math:`(B, 2r+1, H, W)`;
              cues (with ``cue_channels``): :math:`(B, K, H, W)`
            - Output: :class:`RefinerOutput` of three :math:`(B, 1, H, W)` tensors

        Example:
            >>> model = BayesianRefiner()
            >>> d, v, s = torch.rand(1, 1, 8, 8), torch.rand(1, 7, 8, 8), torch.ones(1, 7, 8, 8)
            >>> with mc_mode(model):
            ...     torch.equal(model.predict(d, v, s).disparity, model.predict(d, v, s).disparity)
            True
        """
        with eval_mode(self), stochastic_layers(self, sample=False):
            return self(d_raw, cost_volume, support, cues)

    @torch.no_grad()
    def predict_mc(
        self,
        d_raw: torch.Tensor,
        cost_volume: torch.Tensor,
        support: torch.Tensor,
        passes: int = 16,
        cues: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``passes`` Monte-Carlo passes: mean and standard deviation of d_hat, mean p_out."""
        check_finite_number(passes, "passes", minimum=2, integer=True)
        with eval_mode(self), mc_mode(self):
            outs = [self(d_raw, cost_volume, support, cues) for _ in range(passes)]
        disp = torch.stack([o.disparity for o in outs])
        return disp.mean(0), disp.std(0), torch.stack([o.p_out for o in outs]).mean(0)
