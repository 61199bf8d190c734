"""Training configuration: a frozen dataclass, named presets, ``key=value`` overrides, JSON round trip."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from lcps_model.config import ModelConfig, model_preset
from lcps_model.data.augment import AugmentConfig
from lcps_model.evaluate import PostprocessConfig
from lcps_model.losses import LossConfig


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (SPEC §6); saved as ``config.json`` in the run folder.

    Attributes:
        model: model preset name (lcps_model.config.model_preset, e.g. "nuscenes" = full LCPS,
            "nuscenes-baseline" = LiDAR only); class counts come from the shard manifest.
        fusion: override of the preset's ``ModelConfig.fusion`` ("none" | "sc" | "pvp"), or None.
        sara: override of the preset's ``ModelConfig.sara``, or None.
        use_fog: override of the preset's ``ModelConfig.use_fog``, or None.
        image_weights: local torchvision ``resnet18`` state-dict file for the image branch's
            encoder (ImageNet initialisation), or None (random initialisation; never downloaded).
        init_from: an ``lcps-train`` checkpoint whose weights initialise every tensor of the same
            name and shape (``lcps_model.train.warm_start``), e.g. a LiDAR-only run for a fused
            model: the LiDAR path starts trained, the image branch / fused Linear / PVP fresh. Only
            the weights are used (not the optimiser or the step); None: no warm start.
        epochs: passes over the training shards; ignored when ``max_steps`` is set.
        max_steps: optimiser steps of the whole run, or None to use ``epochs``.
        batch_size: frames per step per process (paper: 2 per GPU).
        lr: Adam learning rate (paper: 0.004).
        lr_decay_at: fraction of the run after which the rate is multiplied by ``lr_decay_factor``
            (paper: epoch 100 of 120).
        lr_decay_factor: paper: 0.1 (0.004 -> 0.0004).
        weight_decay: Adam weight decay.
        grad_clip: clip the gradient norm to this value, or None.
        seed: seeds the weights, the frame order and the augmentation.
        workers: DataLoader worker processes (results do not depend on it).
        augment: training augmentation ranges; ``use_augment`` False trains on raw frames.
        use_augment: apply ``augment`` during training (never at evaluation).
        loss: loss weights and masks.
        postprocess: panoptic grouping used by validation.
        load_images: read the camera images even for a LiDAR-only model (a model with an image
            branch always reads them).
        val_every_steps: validate every N steps, or None for the end of every epoch.
        max_val_frames: validate on the first N frames only, or None for all.
        log_every: write a metrics line every N steps.
        checkpoint_every: write last.pt every N steps (also at every epoch end and at the end).
        sync_bn: convert BatchNorm to SyncBatchNorm under multi-GPU DDP.
    """

    model: str = "nuscenes"
    fusion: str | None = None
    sara: bool | None = None
    use_fog: bool | None = None
    image_weights: str | None = None
    init_from: str | None = None
    epochs: int = 120
    max_steps: int | None = None
    batch_size: int = 2
    lr: float = 0.004
    lr_decay_at: float = 100.0 / 120.0
    lr_decay_factor: float = 0.1
    weight_decay: float = 0.0
    grad_clip: float | None = None
    seed: int = 0
    workers: int = 4
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    use_augment: bool = True
    loss: LossConfig = field(default_factory=LossConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    load_images: bool = False
    val_every_steps: int | None = None
    max_val_frames: int | None = None
    log_every: int = 10
    checkpoint_every: int = 500
    sync_bn: bool = False

    def __post_init__(self) -> None:
        positive = {"epochs": self.epochs, "batch_size": self.batch_size, "log_every": self.log_every,
                    "checkpoint_every": self.checkpoint_every}
        for name in ("max_steps", "val_every_steps", "max_val_frames"):
            if getattr(self, name) is not None:
                positive[name] = getattr(self, name)
        for name, value in positive.items():
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"TrainConfig.{name}={value!r} must be a positive integer.")
        if not self.lr > 0:
            raise ValueError(f"TrainConfig.lr={self.lr} must be > 0.")
        if not 0.0 < self.lr_decay_at <= 1.0:
            raise ValueError(f"TrainConfig.lr_decay_at={self.lr_decay_at} must be a run fraction in (0, 1].")
        if self.workers < 0:
            raise ValueError(f"TrainConfig.workers={self.workers} must be >= 0.")

    def model_config(self, classes: dict[str, Any]) -> ModelConfig:
        """The run's ModelConfig: the ``model`` preset with the switch overrides and the class block.

        Args:
            classes: the shard manifest's ``classes`` block (``names``, ``things``).

        Raises:
            ValueError: unknown preset or an invalid switch combination (e.g. sara without fusion).
        """
        switches = {"fusion": self.fusion, "sara": self.sara, "use_fog": self.use_fog}
        return dataclasses.replace(model_preset(self.model), num_classes=len(classes["names"]),
                                   thing_classes=tuple(int(t) for t in classes["things"]),
                                   **{k: v for k, v in switches.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Inverse of ``to_dict`` (unknown keys are an error)."""
        return _build(cls, data, "TrainConfig")


def _nuscenes() -> TrainConfig:
    return TrainConfig()


def _semantickitti() -> TrainConfig:
    return TrainConfig(model="semantickitti", postprocess=PostprocessConfig())


def _tiny() -> TrainConfig:
    # CPU tests and the demo: coarse grid, a couple of epochs, no worker processes.
    return TrainConfig(model="tiny", epochs=2, workers=0, log_every=1, checkpoint_every=50)


TRAIN_PRESETS = {"nuscenes": _nuscenes, "semantickitti": _semantickitti, "tiny": _tiny}


def train_preset(name: str) -> TrainConfig:
    """A named training configuration: "nuscenes" / "semantickitti" (paper schedule: 120 epochs,
    batch 2, Adam 0.004 decayed x0.1 after 100/120 of the run) or "tiny" (CPU tests and demo)."""
    if name not in TRAIN_PRESETS:
        raise ValueError(f"unknown training preset {name!r}; valid presets: {', '.join(TRAIN_PRESETS)}")
    return TRAIN_PRESETS[name]()


def apply_overrides(cfg: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Return ``cfg`` with ``key=value`` overrides applied; dotted keys reach nested configs.

    Values are parsed as JSON (``0.5``, ``true``, ``null``, ``[1, 2]``), else taken as strings.
    Example: ``["lr=0.001", "augment.flip_x_prob=0", "loss.center_mask=occupied"]``.

    Raises:
        ValueError: a malformed item, an unknown key (listing the valid ones) or a bad value.
    """
    data = cfg.to_dict()
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r} is not of the form key=value (e.g. lr=0.001).")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        node = data
        parts = key.strip().split(".")
        for depth, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                valid = sorted(node) if isinstance(node, dict) else []
                raise ValueError(f"override {item!r}: unknown key {'.'.join(parts[:depth + 1])!r}; valid: {valid}")
            if depth == len(parts) - 1:
                if isinstance(node[part], dict):
                    raise ValueError(f"override {item!r}: {key!r} is a group; set one of {sorted(node[part])}.")
                node[part] = value
            else:
                node = node[part]
    return TrainConfig.from_dict(data)


def _build(cls: type, data: dict[str, Any], where: str):
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {data!r}.")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid: {sorted(names)}.")
    kwargs = {k: _coerce(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ValueError(f"{where}: {err}") from None


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """Check / convert a JSON value to the annotated type (ints to floats, lists to tuples)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(option, value, where)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if errors else f"{where}: got {value!r}.")
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where)
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"{where}: got {value!r}, expected one of {typing.get_args(hint)}.")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}.")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return tuple(value if item is Any else [_coerce(item, v, where) for v in value])
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}.")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}.")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}.")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}.")
        return value
    return value
