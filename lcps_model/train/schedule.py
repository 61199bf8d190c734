"""Learning-rate schedules (docs/design.md, Training): the paper's single step decay scaled to the
run length, or the official per-epoch MultiStepLR."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from lcps_model.train.config import TrainConfig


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


def epoch_milestones(optimizer: torch.optim.Optimizer, milestone_epochs: tuple[int, ...], gamma: float,
                     steps_per_epoch: int) -> torch.optim.lr_scheduler.MultiStepLR:
    """The official schedule: lr x ``gamma`` from the first step of each epoch in ``milestone_epochs``
    (MultiStepLR stepped once per optimiser step, so its milestones are ``epoch * steps_per_epoch``)."""
    return torch.optim.lr_scheduler.MultiStepLR(
        optimizer, milestones=[e * steps_per_epoch for e in milestone_epochs], gamma=gamma)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: "TrainConfig", total_steps: int,
                    steps_per_epoch: int) -> torch.optim.lr_scheduler.MultiStepLR:
    """The schedule ``cfg.lr_schedule`` names (a ``TrainConfig``), stepped once per optimiser step.

    Args:
        total_steps: optimiser steps of the whole run (for the "paper" fraction).
        steps_per_epoch: optimiser steps per epoch (for the "official" epochs).
    """
    if cfg.lr_schedule == "official":
        return epoch_milestones(optimizer, cfg.lr_milestone_epochs, cfg.lr_milestone_gamma, steps_per_epoch)
    return step_decay(optimizer, total_steps, cfg.lr_decay_at, cfg.lr_decay_factor)
