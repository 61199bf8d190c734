"""Training losses: Lovasz-softmax and the LCPS panoptic loss (docs/design.md, "Losses")."""

from lcps_model.train.losses.lovasz import lovasz_grad, lovasz_softmax
from lcps_model.train.losses.panoptic_loss import (
    LOSS_PRESETS,
    LossConfig,
    LossTerms,
    loss_preset,
    panoptic_loss,
)

__all__ = ["LOSS_PRESETS", "LossConfig", "LossTerms", "loss_preset", "lovasz_grad",
           "lovasz_softmax", "panoptic_loss"]
