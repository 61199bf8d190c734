"""One training step: the forward pass with its targets and loss terms, then the optimiser step
(``train()`` runs it for every batch; ``benchmarks/train_bench.py`` times it)."""

from __future__ import annotations

from typing import Callable


import torch
from torch import nn

from lcps_model.nn.config import ModelConfig
from lcps_model.data.collate import Batch, network_input
from lcps_model.train.finite_weights import non_finite_tensors
from lcps_model.train.losses import LossConfig, LossTerms, panoptic_loss
from lcps_model.nn.network import NetOutput
from lcps_model.train.targets import bev_instance_targets, voxel_labels


def forward_loss(net: nn.Module, batch: Batch, model_cfg: ModelConfig, loss_cfg: LossConfig) -> tuple[LossTerms, NetOutput]:
    """Run ``net`` on a labelled batch and compute every loss term (docs/design.md, Losses).

    Args:
        net: LCPSNet (or its DDP wrapper); called on ``network_input(batch, model_cfg.uses_images)``
            (images and pairs for a fused model) with the point labels (SARA's optional
            ground-truth region class).
        batch: a labelled batch on the net's device.
        model_cfg: grid and thing classes used for the targets.
        loss_cfg: weights and masks.

    Returns:
        (loss terms, raw network output). With SARA the terms include L_2D: the cross-entropy of
        the pixel-classifier logits of every pair that reached the image branch against its
        point's label (``sem_labels[out.pair_point]``; noise skipped only when ``loss_cfg.noise`` is
        "ignored"), weight
        ``loss_cfg.pixel_weight``; with FOG the BCE term, weight ``loss_cfg.fog_weight``.

    Raises:
        ValueError: the batch has no labels.
    """
    if batch.sem_labels is None or batch.inst_labels is None:
        raise ValueError(f"frames {batch.tokens} have no labels; training needs labelled shards.")
    out: NetOutput = net(network_input(batch, model_cfg.uses_images), point_labels=batch.sem_labels)
    sem_voxel = voxel_labels(out.point_voxel, batch.sem_labels, out.voxel_logits.shape[0], model_cfg.num_classes,
                             ignore_index=loss_cfg.ignore_index, noise_trained=loss_cfg.noise == "trained")
    things = torch.tensor(model_cfg.thing_classes, dtype=torch.int64, device=batch.sem_labels.device)
    targets = bev_instance_targets(
        batch.points.xyz[:, :2],
        out.point_grid_index[:, :2],
        batch.points.batch_index,
        batch.inst_labels,
        torch.isin(batch.sem_labels, things),
        batch.batch_size,
        model_cfg.grid,
    )
    pixel_labels = None if out.pair_logits is None else batch.sem_labels[out.pair_point]
    terms = panoptic_loss(out.voxel_logits, sem_voxel, out.center, out.offset, targets, fog_logits=out.fog,
                          pixel_logits=out.pair_logits, pixel_labels=pixel_labels, config=loss_cfg)
    return terms, out


class NonFiniteLoss(RuntimeError):
    """The step's loss is NaN or infinite (on this or, under DDP, another rank); ``terms`` holds this rank's terms."""

    def __init__(self, terms: dict[str, float]) -> None:
        super().__init__(f"loss is not finite; terms {terms}")
        self.terms = terms


class NonFiniteWeights(RuntimeError):
    """The optimiser step left NaN / inf weights (on this or, under DDP, another rank); ``names`` lists
    this rank's offending parameters. The caller must not save the network."""

    def __init__(self, names: list[str], terms: dict[str, float]) -> None:
        super().__init__(f"weights are not finite after the step: {names[:3]}")
        self.names = names
        self.terms = terms


def train_step(net: nn.Module, optimizer: torch.optim.Optimizer, batch: Batch, model_cfg: ModelConfig,
               loss_cfg: LossConfig, grad_clip: float | None = None,
               all_finite: Callable[[bool], bool] = lambda ok: ok) -> tuple[LossTerms, NetOutput]:
    """One optimiser step: :func:`forward_loss`, a finite-loss check, zero_grad, backward, gradient
    clipping, ``optimizer.step()`` and a finite-weights check (the learning-rate schedule is the caller's).

    Args:
        net, batch, model_cfg, loss_cfg: as :func:`forward_loss`.
        optimizer: the optimiser over ``net``'s parameters.
        grad_clip: clip the gradient norm to this value, or None.
        all_finite: combines this rank's "the loss is finite" with the other ranks' (DDP: an
            all-reduce), so every rank stops together.

    Raises:
        NonFiniteLoss: the loss is not finite on some rank; nothing was updated.
        NonFiniteWeights: the update made a weight NaN / inf on some rank (e.g. ``lr`` too large);
            the network in memory is unusable and must not be saved.
    """
    terms, out = forward_loss(net, batch, model_cfg, loss_cfg)
    if not all_finite(bool(torch.isfinite(terms.total))):
        raise NonFiniteLoss(terms.as_dict())
    optimizer.zero_grad(set_to_none=True)
    terms.total.backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    optimizer.step()
    bad = non_finite_tensors(net.named_parameters())
    if not all_finite(not bad):
        raise NonFiniteWeights(bad, terms.as_dict())
    return terms, out
