"""Tuning the outlier branch alone on labelled scenes: ``p_out`` learns a domain, the disparity stays.

The refiner's outlier branch (``refiner.outlier`` and ``refiner.head``) reads the trunk's
features (the context and the shared regression layers) and never feeds them back, so it can be
tuned on its own: the trunk's features of each scene are computed once
(:func:`outlier_features`), and only the branch's weights move. Every refined disparity is the
untuned refiner's, bit for bit; only ``p_out``, and with it the semi-dense map's choice of
pixels, changes.

The labels are ``|d_hat - d_gt| > outlier_px`` on the pixels the map could take (evaluable and
passed by the hard screens); the loss is their binary cross-entropy in the single pass the
pipeline runs (dropout flattened, variational layers at their means), with the head's
calibration kept, plus an L2 pull to the starting weights so a few scenes cannot wreck it
(``docs/results/real_outlier_tuning/``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F

from kstereo.core.checks import check_finite_number, check_shape
from kstereo.core.modes import eval_mode
from kstereo.models import BayesianRefiner
from kstereo.models.sampling import stochastic_layers

__all__ = [
    "OutlierFeatures",
    "branch_p_out",
    "branch_parameters",
    "branch_state",
    "outlier_features",
    "pair_features",
    "tune_outlier_branch",
]


class OutlierFeatures(NamedTuple):
    """What the outlier branch reads on one scene, and its labels.

    ``features`` :math:`(1, C, H, W)`: the branch's input (context and shared features);
    ``delta`` :math:`(1, 1, H, W)`: the regression's correction (the calibration's evidence reads
    it); ``cues``: the refiner's cue channels or ``None``; ``outlier`` (bool) and ``counted``
    (bool) :math:`(1, 1, H, W)`: the label and the pixels the loss counts; ``disparity``
    :math:`(1, 1, H, W)`: the refined disparity the labels were taken from (tuning keeps it).
    """

    features: torch.Tensor
    delta: torch.Tensor
    cues: torch.Tensor | None
    outlier: torch.Tensor
    counted: torch.Tensor
    disparity: torch.Tensor


def _check_branch(refiner: BayesianRefiner) -> None:
    if refiner.outlier is None:
        raise ValueError("this refiner has no outlier branch (outlier_branch=False): there is nothing to tune")


@torch.no_grad()
def outlier_features(
    refiner: BayesianRefiner,
    d_raw: torch.Tensor,
    cost_volume: torch.Tensor,
    support: torch.Tensor,
    cues: torch.Tensor | None,
    ground_truth: torch.Tensor,
    counted: torch.Tensor,
    outlier_px: float = 1.0,
) -> OutlierFeatures:
    """The trunk's features of one scene (single pass) with its outlier labels.

    Args:
        refiner: the refiner whose branch will be tuned.
        d_raw, cost_volume, support, cues: the refiner's inputs.
        ground_truth: any value where ``counted`` is False.
        counted: bool: the pixels the loss counts (e.g. evaluable and passed by the
            selection's hard screens).
        outlier_px: an outlier is off by more than this (px, at the input's resolution).

    Shape:
        - d_raw, ground_truth, counted: :math:`(1, 1, H, W)`; cost_volume, support:
          :math:`(1, 2r+1, H, W)`; cues: :math:`(1, K, H, W)`
        - Output: :class:`OutlierFeatures`, ``features`` :math:`(1, C, H, W)` and the rest
          :math:`(1, 1, H, W)` (``cues``: the first ``cue_channels`` of the cues)

    Raises:
        ValueError: the refiner has no outlier branch, ``counted`` is not a bool mask of the
            ground truth's shape, or the inputs do not fit the refiner.

    Example:
        >>> refiner = BayesianRefiner(radius=2)
        >>> d, v, s = torch.full((1, 1, 8, 8), 4.0), torch.rand(1, 5, 8, 8), torch.ones(1, 5, 8, 8)
        >>> everywhere = torch.ones_like(d, dtype=torch.bool)
        >>> scene = outlier_features(refiner, d, v, s, None, torch.full_like(d, 4.5), everywhere)
        >>> tuple(scene.features.shape), bool(scene.outlier.any())
        ((1, 96, 8, 8), False)
    """
    _check_branch(refiner)
    check_shape(ground_truth, "ground_truth", ["1", "1", "H", "W"])
    if counted.dtype != torch.bool or counted.shape != ground_truth.shape:
        raise ValueError(f"counted must be a bool mask of ground_truth's shape {tuple(ground_truth.shape)}")
    check_finite_number(outlier_px, "outlier_px", minimum=0.0)
    with eval_mode(refiner), stochastic_layers(refiner, sample=False):
        refiner._check_inputs(d_raw, cost_volume, support, cues)
        context = refiner.context(refiner.stem(refiner.features(d_raw, cost_volume, support, cues)))
        shared = refiner.shared(context)
        delta = refiner.regression(shared)
    disparity = d_raw + delta
    outlier = (disparity - ground_truth).abs() > outlier_px
    kept = None if cues is None else cues[:, : refiner.cue_channels].clone()
    return OutlierFeatures(torch.cat([context, shared], 1), delta, kept, outlier & counted, counted, disparity)


@torch.no_grad()
def pair_features(pipeline, pair: dict, outlier_px: float = 1.0) -> OutlierFeatures:
    """:func:`outlier_features` of a labelled pair through a pipeline with hard screens: matched
    (searched to the pair's own ``max_disparity`` where it gives one), labelled on the evaluable
    pixels (as the evaluation counts them) that the pipeline's screens pass.

    Args:
        pipeline: a :class:`~kstereo.inference.StereoPipeline` whose refiner will be tuned.
        pair: ``left``, ``right`` :math:`(C, H, W)`, ``disparity`` :math:`(1, H, W)` (``inf`` or
            0 where unknown), optional ``mask``, ``max_disparity`` and ``name``, as
            :func:`~kstereo.evaluation.datasets.real_pairs` gives them.
        outlier_px: an outlier is off by more than this (px, at the pair's resolution).

    Shape:
        - Output: :class:`OutlierFeatures` of :math:`(1, \\cdot, H, W)` tensors

    Raises:
        ValueError: the pipeline folds its screens into ``p_out`` (no pixel is refused outright),
            or the pair lacks what the evaluation needs.

    Example:
        >>> from kstereo.data.render import RenderConfig, render_scene
        >>> from kstereo.inference import Selection, StereoPipeline
        >>> pair = render_scene(3, RenderConfig(height=40, width=64, min_disparity=2, max_disparity=10, supersample=1))
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), 14, Selection(screen_calibration=None), levels=2)
        >>> scene = pair_features(pipe, pair)
        >>> tuple(scene.counted.shape), bool(scene.counted[..., :14].any())  # left of the range: not evaluable
        ((1, 1, 40, 64), False)
    """
    from kstereo.evaluation.runner import labelled_stage

    if pipeline.selection.calibrated:
        raise ValueError("tune with hard screens: this pipeline folds its screens into p_out")
    pipe, stage, gt, known = labelled_stage(pipeline, pair)
    match = stage.match
    device = match.disparity.device
    counted = known.to(device) & pipe.candidates(stage)
    cues = stage.cues if pipe.refiner.cue_channels else None  # the stage holds them for any refiner
    return outlier_features(
        pipe.refiner, match.disparity, match.cost_volume, match.support, cues, gt.to(device), counted, outlier_px
    )


def branch_p_out(refiner: BayesianRefiner, scene: OutlierFeatures) -> torch.Tensor:
    """``p_out`` of a scene's features through the branch, in the pipeline's single pass
    (differentiable in the branch's weights).

    Shape:
        - scene: :class:`OutlierFeatures` of this refiner
        - Output: :math:`(1, 1, H, W)`

    Example:
        >>> refiner = BayesianRefiner(radius=2)
        >>> d, v, s = torch.full((1, 1, 8, 8), 4.0), torch.rand(1, 5, 8, 8), torch.ones(1, 5, 8, 8)
        >>> scene = outlier_features(refiner, d, v, s, None, d, torch.ones_like(d, dtype=torch.bool))
        >>> with torch.no_grad():
        ...     torch.allclose(branch_p_out(refiner, scene), refiner.predict(d, v, s).p_out, atol=1e-6)
        True
    """
    _check_branch(refiner)
    with eval_mode(refiner), stochastic_layers(refiner, sample=False):
        logit = refiner.head.logits(refiner.outlier(scene.features))
        p_out = refiner.p_out_from_logit(logit, scene.delta, scene.cues)
    return torch.sigmoid(p_out) if refiner.head.return_logits else p_out


def branch_parameters(refiner: BayesianRefiner) -> dict[str, torch.nn.Parameter]:
    """The branch's weights that tuning moves: its point weights and variational means (the
    variational scales stay, so Monte-Carlo passes keep the trained spread).

    Example:
        >>> names = branch_parameters(BayesianRefiner())
        >>> "outlier.0.weight" in names, any(n.endswith("_rho") for n in names)
        (True, False)
    """
    _check_branch(refiner)
    named = [*refiner.outlier.named_parameters("outlier"), *refiner.head.named_parameters("head")]
    return {name: p for name, p in named if not name.endswith("_rho")}


def branch_state(refiner: BayesianRefiner) -> dict[str, torch.Tensor]:
    """The outlier branch's entries of the state dict: pass them as ``state_changes`` to
    :func:`~kstereo.inference.weights.save_weights` to write tuned weights.

    Example:
        >>> sorted(branch_state(BayesianRefiner()))[:2]
        ['head.horizontal.weight', 'head.reduce.bias']
    """
    _check_branch(refiner)
    return {k: v.detach() for k, v in refiner.state_dict().items() if k.startswith(("outlier.", "head."))}


def _scene_loss(refiner: BayesianRefiner, scene: OutlierFeatures) -> torch.Tensor:
    p_out = branch_p_out(refiner, scene).clamp(1e-7, 1 - 1e-7)
    counted = scene.counted.to(p_out.dtype)
    bce = F.binary_cross_entropy(p_out, scene.outlier.to(p_out.dtype), reduction="none")
    return (bce * counted).sum() / counted.sum().clamp_min(1.0)


def tune_outlier_branch(
    refiner: BayesianRefiner,
    scenes: Sequence[OutlierFeatures],
    weights: Sequence[float] | None = None,
    epochs: int = 40,
    lr: float = 1e-3,
    pull: float = 1e-3,
    seed: int = 0,
    progress: bool = False,
) -> BayesianRefiner:
    """A copy of ``refiner`` whose outlier branch is tuned on ``scenes``; the rest is unchanged.

    Shape:
        - scenes: :class:`OutlierFeatures` of this refiner, each :math:`(1, \\cdot, H_i, W_i)`
        - Output: a :class:`~kstereo.models.BayesianRefiner` in eval mode

    Each epoch takes one Adam step per scene, in an order drawn with ``seed``; a step's loss is
    ``weights[i]`` (default 1) times the scene's mean binary cross-entropy over its counted
    pixels, plus ``pull * sum (w - w_0)^2`` over the tuned weights.

    Raises:
        ValueError: no scene, a scene without counted pixels or with another refiner's
            features, a weight per scene missing, no outlier branch, or a bad setting.

    Example:
        >>> gen = torch.Generator().manual_seed(0)
        >>> refiner = BayesianRefiner(radius=2)
        >>> d, v, s = torch.full((1, 1, 8, 8), 4.0), torch.rand(1, 5, 8, 8, generator=gen), torch.ones(1, 5, 8, 8)
        >>> gt = torch.where(torch.rand(1, 1, 8, 8, generator=gen) < 0.5, 4.0, 9.0)
        >>> scene = outlier_features(refiner, d, v, s, None, gt, torch.ones_like(d, dtype=torch.bool))
        >>> tuned = tune_outlier_branch(refiner, [scene], epochs=5)
        >>> torch.equal(tuned.regression[0].weight, refiner.regression[0].weight)  # only the branch moves
        True
    """
    if not scenes:
        raise ValueError("tune_outlier_branch needs at least one scene")
    weights = [1.0] * len(scenes) if weights is None else [float(w) for w in weights]
    if len(weights) != len(scenes):
        raise ValueError(f"{len(weights)} weights for {len(scenes)} scenes")
    for w in weights:
        check_finite_number(w, "a scene weight", minimum=0.0)
    _check_branch(refiner)
    width = refiner.outlier[0].in_channels  # the branch's input: context and shared features
    for i, scene in enumerate(scenes):
        if scene.features.shape[1] != width:
            raise ValueError(
                f"scene {i} holds {scene.features.shape[1]} feature channels, this refiner's outlier branch reads "
                f"{width}: compute its features with outlier_features of this refiner"
            )
        if not bool(scene.counted.any()):
            raise ValueError(f"scene {i} counts no pixel: nothing to learn from it")
    check_finite_number(epochs, "epochs", minimum=1, integer=True)
    check_finite_number(lr, "lr", minimum=0.0)
    check_finite_number(pull, "pull", minimum=0.0)
    tuned = copy.deepcopy(refiner)
    for p in tuned.parameters():
        p.requires_grad_(False)
    params = branch_parameters(tuned)
    start = {name: p.detach().clone() for name, p in params.items()}
    for p in params.values():
        p.requires_grad_(True)
    optimiser = torch.optim.Adam(params.values(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    epoch_iter = range(epochs)
    if progress:
        from tqdm.auto import tqdm

        epoch_iter = tqdm(epoch_iter, desc="tuning the outlier branch", unit="epoch")
    for _ in epoch_iter:
        for i in torch.randperm(len(scenes), generator=gen).tolist():
            optimiser.zero_grad(set_to_none=True)
            loss = weights[i] * _scene_loss(tuned, scenes[i])
            loss = loss + pull * sum(((p - start[n]) ** 2).sum() for n, p in params.items())
            loss.backward()
            optimiser.step()
    for p in tuned.parameters():
        p.requires_grad_(True)
    return tuned.eval()
