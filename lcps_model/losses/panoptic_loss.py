"""The LCPS training loss with explicit, configurable masking (SPEC §6, §11.4, §11.5).

L = sem_w (CE + Lovasz) + center_w MSE(center) + offset_w L1(offset) + fog_w BCE(FOG)
    + pixel_w CE_2D, defaults 1, 100, 10, 1, 1.

Masking defaults (the official code intends masks but they have no effect, SPEC §11.5):

* center: MSE over all BEV cells (``center_mask="all"``), as in Panoptic-PolarNet, so empty
  cells learn a zero heatmap; ``"occupied"`` averages over cells holding points only.
* offset: per-cell L1 norm ``|d_rho| + |d_phi|`` averaged over cells holding points of a thing
  instance (``offset_mask="thing_cells"``); ``"all"`` averages over every cell (target 0 off
  instances).
* FOG: BCE-with-logits over all cells (``fog_mask="all"``) or occupied cells only.

Masked cells contribute neither value nor gradient; an empty mask gives an exact zero.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lcps_model.losses.lovasz import lovasz_softmax
from lcps_model.targets import BevTargets


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and masks (see the module docstring for the masking semantics)."""

    sem_weight: float = 1.0
    center_weight: float = 100.0
    offset_weight: float = 10.0
    fog_weight: float = 1.0
    pixel_weight: float = 1.0
    ignore_index: int = 0
    center_mask: Literal["all", "occupied"] = "all"
    offset_mask: Literal["thing_cells", "all"] = "thing_cells"
    fog_mask: Literal["all", "occupied"] = "all"

    def __post_init__(self) -> None:
        allowed = {"center_mask": ("all", "occupied"), "offset_mask": ("thing_cells", "all"),
                   "fog_mask": ("all", "occupied")}
        for name, options in allowed.items():
            if getattr(self, name) not in options:
                raise ValueError(f"LossConfig.{name}={getattr(self, name)!r}; expected one of "
                                 f"{options}")
        for f in fields(self):
            if f.name.endswith("_weight") and not getattr(self, f.name) >= 0:
                raise ValueError(f"LossConfig.{f.name} must be >= 0; got {getattr(self, f.name)}")


LOSS_PRESETS: dict[str, LossConfig] = {
    "paper": LossConfig(),
    "occupied": LossConfig(center_mask="occupied", fog_mask="occupied"),
}
"""Named loss configurations: ``paper`` (SPEC §6 weights, documented default masks) and
``occupied`` (center and FOG supervised on cells holding points only)."""


@dataclass(frozen=True)
class LossTerms:
    """Loss result. Terms are unweighted () tensors; ``total`` is the weighted sum.

    ``fog`` / ``pixel`` are None when their inputs were not given.
    """

    total: Tensor
    sem_ce: Tensor
    sem_lovasz: Tensor
    center: Tensor
    offset: Tensor
    fog: Tensor | None = None
    pixel: Tensor | None = None

    def as_dict(self) -> dict[str, float]:
        """Present terms as detached Python floats, for logging."""
        return {f.name: float(getattr(self, f.name).detach())
                for f in fields(self) if getattr(self, f.name) is not None}


def _masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of (B, 1, R, P) ``values`` over True cells of ``mask``; all cells when None."""
    if mask is None:
        return values.mean()
    kept = torch.where(mask, values, torch.zeros((), dtype=values.dtype, device=values.device))
    return kept.sum() / mask.sum().clamp_min(1)


def _cross_entropy(logits: Tensor, labels: Tensor, ignore_index: int) -> Tensor:
    """Mean CE over non-ignored rows; exact zero (with graph) when every row is ignored."""
    if not bool((labels != ignore_index).any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits, labels, ignore_index=ignore_index)


def _check_map(name: str, t: Tensor, shape: tuple[int, ...]) -> None:
    if tuple(t.shape) != shape:
        raise ValueError(f"{name} has shape {tuple(t.shape)}; expected {shape}")


def panoptic_loss(
    sem_logits: Tensor,
    sem_labels: Tensor,
    center_pred: Tensor,
    offset_pred: Tensor,
    targets: BevTargets,
    fog_logits: Tensor | None = None,
    pixel_logits: Tensor | None = None,
    pixel_labels: Tensor | None = None,
    config: LossConfig = LossConfig(),
) -> LossTerms:
    """All LCPS loss terms for one batch.

    Args:
        sem_logits: (V, M) float semantic logits of the sparse voxels.
        sem_labels: (V,) int64 voxel labels (``targets.voxel_labels``).
        center_pred: (B, 1, R, P) float predicted heatmap in target space (e.g. after sigmoid).
        offset_pred: (B, 2, R, P) float predicted offsets in cells (rho, phi).
        targets: ``BevTargets`` of the batch (same B, R, P).
        fog_logits: optional (B, 1, R, P) float FOG logits (before sigmoid).
        pixel_logits: optional (Q, M) float pixel-classifier logits at projected pixels (L_2D;
            logits, not probabilities, SPEC §11.4).
        pixel_labels: (Q,) int64 labels of those pixels; required with ``pixel_logits``.
        config: weights and masks.

    Returns:
        ``LossTerms``.
    """
    if sem_logits.ndim != 2 or sem_labels.shape != sem_logits.shape[:1]:
        raise ValueError(f"sem_logits must be (V, M) and sem_labels (V,); got "
                         f"{tuple(sem_logits.shape)} and {tuple(sem_labels.shape)}")
    b, _, r, p = targets.center.shape
    _check_map("center_pred", center_pred, (b, 1, r, p))
    _check_map("offset_pred", offset_pred, (b, 2, r, p))

    sem_ce = _cross_entropy(sem_logits, sem_labels, config.ignore_index)
    sem_lovasz = lovasz_softmax(F.softmax(sem_logits, dim=1), sem_labels,
                                ignore_index=config.ignore_index)

    center_mask = targets.occupied if config.center_mask == "occupied" else None
    center = _masked_mean((center_pred - targets.center) ** 2, center_mask)

    offset_mask = targets.offset_mask if config.offset_mask == "thing_cells" else None
    offset_l1 = (offset_pred - targets.offset).abs().sum(dim=1, keepdim=True)
    offset = _masked_mean(offset_l1, offset_mask)

    total = (config.sem_weight * (sem_ce + sem_lovasz) + config.center_weight * center
             + config.offset_weight * offset)

    fog = None
    if fog_logits is not None:
        _check_map("fog_logits", fog_logits, (b, 1, r, p))
        bce = F.binary_cross_entropy_with_logits(fog_logits, targets.foreground, reduction="none")
        fog = _masked_mean(bce, targets.occupied if config.fog_mask == "occupied" else None)
        total = total + config.fog_weight * fog

    pixel = None
    if pixel_logits is not None:
        if pixel_labels is None or pixel_labels.shape != pixel_logits.shape[:1]:
            raise ValueError("pixel_labels (Q,) must accompany pixel_logits (Q, M); got "
                             f"{None if pixel_labels is None else tuple(pixel_labels.shape)}")
        pixel = _cross_entropy(pixel_logits, pixel_labels, config.ignore_index)
        total = total + config.pixel_weight * pixel

    return LossTerms(total=total, sem_ce=sem_ce, sem_lovasz=sem_lovasz, center=center,
                     offset=offset, fog=fog, pixel=pixel)


class PanopticLoss(nn.Module):
    """``nn.Module`` wrapper of ``panoptic_loss`` holding a ``LossConfig`` (no parameters)."""

    def __init__(self, config: LossConfig = LossConfig()) -> None:
        super().__init__()
        self.config = config

    def forward(
        self,
        sem_logits: Tensor,
        sem_labels: Tensor,
        center_pred: Tensor,
        offset_pred: Tensor,
        targets: BevTargets,
        fog_logits: Tensor | None = None,
        pixel_logits: Tensor | None = None,
        pixel_labels: Tensor | None = None,
    ) -> LossTerms:
        """See ``panoptic_loss``."""
        return panoptic_loss(sem_logits, sem_labels, center_pred, offset_pred, targets,
                             fog_logits, pixel_logits, pixel_labels, self.config)
