"""Mixed precision of a training run (``TrainConfig.precision``; docs/training.md, Precision).

* "fp32": no autocast.
* "bf16": ``torch.autocast(dtype=torch.bfloat16)`` around the network's forward, on CPU and CUDA;
  bfloat16 has float32's exponent range, so no loss scaling.
* "fp16": ``torch.autocast(dtype=torch.float16)`` with a ``torch.amp.GradScaler``, CUDA only
  (the CPU has no fast float16 GEMMs, and torch's CPU autocast is meant for bfloat16).

Parameters, optimiser state, BatchNorm running statistics and checkpoints stay float32; the loss is
computed in float32 from the network's outputs cast back to float32 (``lcps_model.train.step``).
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import ContextManager, Literal

import torch

Precision = Literal["fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp16")
_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}

MIN_LOSS_SCALE = 1e-4
"""Below this fp16 loss scale (from 2**16, about 30 halvings: as many skipped steps in a row) the
run stops: its gradients overflow even at a negligible scale, so the model itself has diverged."""


def check_precision(precision: str, device: torch.device) -> None:
    """Refuse a precision the device cannot train with.

    Raises:
        ValueError: an unknown name (lists the valid ones), or "fp16" on a CPU (names bf16 instead).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}; expected one of {', '.join(PRECISIONS)}.")
    if precision == "fp16" and device.type != "cuda":
        raise ValueError(f"precision 'fp16' needs a CUDA device (with a GradScaler); the run is on {device}. "
                         "Use --precision bf16 for mixed precision on the CPU, or --device cuda.")


def autocast(precision: str, device: torch.device) -> ContextManager:
    """``torch.autocast`` for ``precision`` on ``device``'s type; a no-op context for "fp32"."""
    if precision == "fp32":
        return nullcontext()
    return torch.autocast(device.type, dtype=_DTYPES[precision])


def grad_scaler(precision: str, device: torch.device) -> torch.amp.GradScaler | None:
    """A fresh ``torch.amp.GradScaler`` (initial scale 2**16, halved on overflow, doubled after 2000
    clean steps) for "fp16"; None otherwise."""
    if precision != "fp16":
        return None
    return torch.amp.GradScaler(device.type)


class LossScaleCollapse(RuntimeError):
    """The fp16 loss scale fell below :data:`MIN_LOSS_SCALE`; the message names the step and the fix."""


class LossScaleWatch:
    """Counts the fp16 steps the scaler skipped and stops a run whose scale collapses.

    Call :meth:`before` before each optimiser step and :meth:`after` after it.
    """

    def __init__(self, scaler: torch.amp.GradScaler | None):
        self.scaler = scaler
        self.skipped_total = 0
        self.skipped_in_a_row = 0
        self._scale = 0.0

    def before(self) -> None:
        if self.scaler is not None:
            self._scale = float(self.scaler.get_scale())

    def after(self, step: int) -> bool:
        """Whether the step was skipped (the scale went down: a non-finite gradient).

        Raises:
            LossScaleCollapse: the scale is now below :data:`MIN_LOSS_SCALE`.
        """
        if self.scaler is None:
            return False
        scale = float(self.scaler.get_scale())
        skipped = scale < self._scale
        self.skipped_total += int(skipped)
        self.skipped_in_a_row = self.skipped_in_a_row + 1 if skipped else 0
        if scale < MIN_LOSS_SCALE:
            raise LossScaleCollapse(
                f"step {step}: the fp16 loss scale fell to {scale:.3g} (< {MIN_LOSS_SCALE:g}) after "
                f"{self.skipped_in_a_row} skipped steps in a row: the gradients are not finite even at a "
                "negligible scale. Start a new run from the last good weights (--init-from RUN/last.pt) with "
                "--precision bf16 or fp32, a lower --lr, or grad_clip (--set grad_clip=10).")
        return skipped
