"""Backend selection: spconv 2.x on CUDA when ``import spconv.pytorch`` works, else pure torch.

spconv is an optional extra (``pip install .[spconv]``). It is never used on CPU: its CPU build is
wrong or broken there (docs/design.md, Sparse convolution). The import is attempted at most once per process (cached),
because a failing spconv import can be slow.
"""

from __future__ import annotations

import functools
from types import ModuleType
from typing import Optional, Union

import torch

BACKENDS = ("auto", "torch", "spconv")


@functools.lru_cache(maxsize=1)
def spconv_module() -> Optional[ModuleType]:
    """``spconv.pytorch`` if it imports, else None (any import error counts as unavailable)."""
    try:
        import spconv.pytorch as spconv_pytorch  # noqa: PLC0415 - optional dependency
    except Exception:  # noqa: BLE001 - broken CUDA libs raise OSError/RuntimeError, not ImportError
        return None
    return spconv_pytorch


def backend_name(device: Union[torch.device, str, None] = None) -> str:
    """Backend that ``backend="auto"`` modules use for tensors on ``device``.

    Args:
        device: device of the input features; None means "cuda" when CUDA is available else "cpu".

    Returns:
        "spconv" for CUDA devices when spconv imports, else "torch".
    """
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if torch.device(device).type == "cuda" and spconv_module() is not None:
        return "spconv"
    return "torch"


def resolve_backend(requested: str, device: torch.device) -> str:
    """Concrete backend for a module's ``backend`` setting and the input's device.

    Raises:
        ValueError: unknown setting, or "spconv" requested where it cannot run.
    """
    if requested == "auto":
        return backend_name(device)
    if requested == "torch":
        return "torch"
    if requested == "spconv":
        if device.type != "cuda" or spconv_module() is None:
            raise ValueError(
                f"backend='spconv' needs CUDA inputs and an importable spconv.pytorch; got device "
                f"{device}, spconv importable: {spconv_module() is not None}; use backend='auto' or "
                "'torch', or install the optional extra: pip install '.[spconv]'"
            )
        return "spconv"
    raise ValueError(f"unknown sparse backend {requested!r}; expected one of {BACKENDS}")
