"""Load ImageNet ResNet-18 weights from a local file: torchvision's ``resnet18`` state dict.

Never downloads: the file is given explicitly (``--image-weights PATH``). Two layouts of the torchvision
model zoo's ImageNet ResNet-18 are read (docs/design.md, Network, Image stream):

- ``resnet18-5c106cde.pth``, the file the official LCPS code loads into its SwiftNet encoder: torch's
  legacy .tar format, no ``num_batches_tracked`` buffers (read by :mod:`lcps_model.nn.image.legacy_tar`,
  since ``torch.load(weights_only=True)`` refuses that format);
- ``resnet18-f37072fd.pth`` or any ``torch.save(torchvision.models.resnet18(...).state_dict())``: read
  with ``torch.load(weights_only=True)``.

As in the official code, the keys are torchvision's (``conv1``, ``bn1``, ``layer1``..``layer4``); the
classifier (``fc.*``) is ignored and every other key must match the encoder exactly (name and shape).
``num_batches_tracked`` buffers are optional. Anything else is refused with one line naming the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from lcps_model.nn.image.legacy_tar import is_legacy_tar, load_legacy_tar_state_dict
from lcps_model.nn.image.resnet import ResNet18Encoder

_IGNORED_PREFIX = "fc."
_OPTIONAL_SUFFIX = ".num_batches_tracked"
EXPECTED_FILE = ("the torchvision model zoo's ImageNet resnet18 state dict (resnet18-5c106cde.pth or "
                 "resnet18-f37072fd.pth, or a torchvision resnet18().state_dict() saved with torch.save)")
"""What ``--image-weights`` takes, as the error messages name it."""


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


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def read_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """The ``{name: tensor}`` state dict of a weights file, in either layout of the module docstring.

    Args:
        path: an existing local file.

    Returns:
        CPU tensors by name, in the file's order.

    Raises:
        ValueError: one line naming the file and what was expected, when it is neither layout or does
            not hold a flat ``{name: tensor}`` mapping.
    """
    path = Path(path)
    if is_legacy_tar(path):
        state = load_legacy_tar_state_dict(path)
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several types for foreign / corrupt / unsafe files
            raise ValueError(f"{path}: cannot be read as a torch state dict ({_first_line(exc)}); expected "
                             f"{EXPECTED_FILE}") from None
    flat = isinstance(state, Mapping) and all(isinstance(k, str) and isinstance(v, Tensor) for k, v in state.items())
    if not flat:
        raise ValueError(f"{path}: holds a {type(state).__name__}, not a flat state dict {{name: tensor}}; expected "
                         f"{EXPECTED_FILE}")
    return dict(state)


def load_resnet18_weights(model: nn.Module, path: str | Path) -> WeightLoadReport:
    """Copy a torchvision ``resnet18`` state dict into the model's ResNet-18 encoder, in place.

    Args:
        model: a :class:`ResNet18Encoder`, or a module holding one as ``.encoder``
            (:class:`SwiftNetResNet18`). Its stem stride does not matter (not a parameter).
        path: local file in one of the two layouts of the module docstring.

    Returns:
        A :class:`WeightLoadReport` naming loaded, ignored (``fc.*``) and kept keys.

    Raises:
        FileNotFoundError: when ``path`` is not a file.
        ValueError: one line naming the file and what was expected, when the file is in neither
            layout, is not a state dict of tensors, or its encoder keys / shapes differ from
            torchvision's ``resnet18`` (missing and unexpected keys are listed).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ResNet-18 weights file not found: {path} (pass a local copy of {EXPECTED_FILE}; "
                                "nothing is downloaded)")
    state = read_state_dict_file(path)
    encoder = _encoder_of(model)
    target = encoder.state_dict()
    source = {k: v for k, v in state.items() if not k.startswith(_IGNORED_PREFIX)}
    ignored = sorted(k for k in state if k.startswith(_IGNORED_PREFIX))
    missing = sorted(k for k in target if k not in source and not k.endswith(_OPTIONAL_SUFFIX))
    unexpected = sorted(k for k in source if k not in target)
    if missing or unexpected:
        raise ValueError(f"{path}: not a torchvision resnet18 state dict (expected {EXPECTED_FILE}). Missing keys "
                         f"({len(missing)}): {_short_list(missing) or '-'}; unexpected keys ({len(unexpected)}): "
                         f"{_short_list(unexpected) or '-'}")
    wrong = [f"{k} {tuple(source[k].shape)} (expected {tuple(target[k].shape)})"
             for k in source if source[k].shape != target[k].shape]
    if wrong:
        raise ValueError(f"{path}: tensor shapes differ from resnet18 (expected {EXPECTED_FILE}): {_short_list(wrong)}")

    with torch.no_grad():
        for key, value in source.items():
            target[key].copy_(value)
    kept = sorted(k for k in target if k not in source)
    return WeightLoadReport(loaded=tuple(sorted(source)), ignored=tuple(ignored), kept=tuple(kept))
