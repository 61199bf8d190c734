"""Training: configuration and presets, the loop, checkpoints, DDP context, LR schedule."""

from lcps_model.train.config import TRAIN_PRESETS, TrainConfig, apply_overrides, train_preset
from lcps_model.train.loop import NonFiniteLossError, TrainResult, train

__all__ = ["TRAIN_PRESETS", "NonFiniteLossError", "TrainConfig", "TrainResult", "apply_overrides", "train",
           "train_preset"]
