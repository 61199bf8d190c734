"""Learning-rate schedule: the paper's single step decay, scaled to the run length (docs/design.md, Training)."""

from __future__ import annotations

import torch


def decay_step(total_steps: int, decay_at: float) -> int:
    """First step (0-based) that runs at the decayed rate: ``round(total_steps * decay_at)``.

    The paper trains 120 epochs and decays after 100, i.e. ``decay_at = 100 / 120``.
    """
    return max(1, round(total_steps * decay_at))


def step_decay(optimizer: torch.optim.Optimizer, total_steps: int, decay_at: float,
               factor: float) -> torch.optim.lr_scheduler.MultiStepLR:
    """MultiStepLR stepped once per optimiser step: lr x ``factor`` from ``decay_step`` on."""
    return torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=[decay_step(total_steps, decay_at)],
                                                gamma=factor)
