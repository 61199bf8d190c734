"""Training: the run configuration and its presets, the loop, checkpoints, DDP context, LR schedule."""

from lcps_model.config_io import apply_overrides
from lcps_model.train.config import TrainConfig, check_dataset, run_preset, run_preset_names, with_dataset
from lcps_model.train.loop import NonFiniteLossError, TrainResult, train

__all__ = ["NonFiniteLossError", "TrainConfig", "TrainResult", "apply_overrides", "check_dataset", "run_preset",
           "run_preset_names", "train", "with_dataset"]
