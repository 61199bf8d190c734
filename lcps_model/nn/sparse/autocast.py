"""The dtype the sparse convolutions compute in under ``torch.autocast`` (docs/training.md, Precision)."""

from __future__ import annotations

from typing import Optional

import torch


def autocast_dtype(device: torch.device) -> Optional[torch.dtype]:
    """``torch.autocast``'s lower-precision dtype when it is enabled for ``device``'s type, else None.

    A custom autograd Function is not cast by autocast, so the sparse convolutions ask for the dtype
    themselves and cast their operands to it, as autocast casts those of ``torch.nn.functional.conv3d``.
    """
    if not torch.is_autocast_enabled(device.type):
        return None
    return torch.get_autocast_dtype(device.type)
