"""Training losses: Lovasz-softmax and the LCPS panoptic loss (SPEC §6)."""

from lcps_model.losses.lovasz import lovasz_grad, lovasz_softmax
from lcps_model.losses.panoptic_loss import (
    LOSS_PRESETS,
    LossConfig,
    LossTerms,
    PanopticLoss,
    panoptic_loss,
)

__all__ = ["LOSS_PRESETS", "LossConfig", "LossTerms", "PanopticLoss", "lovasz_grad",
           "lovasz_softmax", "panoptic_loss"]
