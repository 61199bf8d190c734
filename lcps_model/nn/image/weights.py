"""Load ImageNet ResNet-18 weights from a local torchvision ``resnet18`` state-dict file.

Never downloads: the file is given explicitly (``--image-weights PATH``), e.g. torchvision's
``resnet18-f37072fd.pth`` or ``resnet18-5c106cde.pth`` copied by hand. The classifier (``fc.*``) is
ignored; every other key must match the encoder exactly (name and shape). ``num_batches_tracked``
buffers are optional because torchvision's released files omit them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from lcps_model.nn.image.resnet import ResNet18Encoder

_IGNORED_PREFIX = "fc."
_OPTIONAL_SUFFIX = ".num_batches_tracked"


@dataclass(frozen=True)
class WeightLoadReport:
    """What :func:`load_resnet18_weights` did.

    Attributes:
        loaded: encoder keys copied from the file.
        ignored: keys of the file that were not used (the ``fc.*`` classifier).
        kept: encoder keys absent from the file and left as they were (only ``num_batches_tracked``).
    """

    loaded: tuple[str, ...]
    ignored: tuple[str, ...]
    kept: tuple[str, ...]


def _encoder_of(model: nn.Module) -> ResNet18Encoder:
    if isinstance(model, ResNet18Encoder):
        return model
    encoder = getattr(model, "encoder", None)
    if isinstance(encoder, ResNet18Encoder):
        return encoder
    raise TypeError(f"load_resnet18_weights needs a ResNet18Encoder or a model with one as .encoder "
                    f"(e.g. SwiftNetResNet18); got {type(model).__name__}")


def _short_list(keys: list[str], limit: int = 12) -> str:
    more = f" ... (+{len(keys) - limit} more)" if len(keys) > limit else ""
    return ", ".join(keys[:limit]) + more


def load_resnet18_weights(model: nn.Module, path: str | Path) -> WeightLoadReport:
    """Copy a torchvision ``resnet18`` state dict into the model's ResNet-18 encoder, in place.

    Args:
        model: a :class:`ResNet18Encoder`, or a module holding one as ``.encoder``
            (:class:`SwiftNetResNet18`). Its stem stride does not matter (not a parameter).
        path: local file written by ``torch.save(torchvision.models.resnet18(...).state_dict())``.

    Returns:
        A :class:`WeightLoadReport` naming loaded, ignored (``fc.*``) and kept keys.

    Raises:
        FileNotFoundError: when ``path`` is not a file.
        ValueError: when the file is not a state dict of tensors, or its encoder keys / shapes
            differ from torchvision's ``resnet18`` (missing and unexpected keys are listed).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ResNet-18 weights file not found: {path} (pass a local torchvision resnet18 "
                                "state-dict file; nothing is downloaded)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for foreign / corrupt files
        raise ValueError(f"{path}: cannot be read as a torch state dict ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(f"{path}: expected a flat state dict {{name: tensor}} as saved from torchvision "
                         f"resnet18().state_dict(); got {type(state).__name__}")

    encoder = _encoder_of(model)
    target = encoder.state_dict()
    source = {k: v for k, v in state.items() if not k.startswith(_IGNORED_PREFIX)}
    ignored = sorted(k for k in state if k.startswith(_IGNORED_PREFIX))
    missing = sorted(k for k in target if k not in source and not k.endswith(_OPTIONAL_SUFFIX))
    unexpected = sorted(k for k in source if k not in target)
    if missing or unexpected:
        raise ValueError(f"{path}: not a torchvision resnet18 state dict. Missing keys ({len(missing)}): "
                         f"{_short_list(missing) or '-'}; unexpected keys ({len(unexpected)}): "
                         f"{_short_list(unexpected) or '-'}")
    wrong = [f"{k} {tuple(source[k].shape)} (expected {tuple(target[k].shape)})"
             for k in source if source[k].shape != target[k].shape]
    if wrong:
        raise ValueError(f"{path}: tensor shapes differ from resnet18: {_short_list(wrong)}")

    with torch.no_grad():
        for key, value in source.items():
            target[key].copy_(value)
    kept = sorted(k for k in target if k not in source)
    return WeightLoadReport(loaded=tuple(sorted(source)), ignored=tuple(ignored), kept=tuple(kept))
