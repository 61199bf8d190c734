"""Checkpoints: everything needed to continue a run exactly, or to rebuild the model for evaluation.

A checkpoint holds the (unwrapped) model weights, optimiser and scheduler state, the position in
the run (step, epoch, step within the epoch), the best validation PQ, the torch RNG states, and
the resolved train / model configs and class block. The data order and augmentation need no saved
generator: the FrameSampler draws both from generators seeded by (seed, epoch), so
(epoch, step within the epoch) restores them exactly.

Checkpoints are read with ``torch.load(weights_only=True)``: a file whose pickle would call a
function or build an object other than tensors and plain containers is refused, so pointing a
command at a downloaded or foreign ``.pt`` never runs code; NaN / inf weights are refused at save
and load (docs/design.md, Untrusted files and outputs).
"""

from __future__ import annotations

import io
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

from lcps_model.nn.config import ModelConfig
from lcps_model.nn.network import LCPSNet
from lcps_model.train.finite_weights import check_finite_weights
from schemas.atomic import write_bytes_atomic

CHECKPOINT_FORMAT = 2
"""2: the official instance side (three decoders, BEV U-Net centre, 2-class FOG). Format 1 had
3x3 conv stacks as BEV heads on a shared z-max of the trunk; its head weights fit nothing here."""


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Atomically write ``state`` (a dict of tensors / plain values) to ``path``.

    Serialised in memory first, so a full disk is a plain ``OSError(ENOSPC)`` naming ``path`` and the
    bytes needed (schemas.atomic), the previous checkpoint stays intact and no temporary file is left.

    Raises:
        ValueError: ``state["model"]`` holds a NaN / inf weight (nothing is written).
    """
    if isinstance(state.get("model"), dict):
        check_finite_weights(state["model"], f"{path}", "not saved (the previous file, if any, is unchanged).")
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, **state}, buffer)
    return write_bytes_atomic(path, buffer.getbuffer())


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by ``save_checkpoint`` (``torch.load(weights_only=True)``).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not an LCPS checkpoint, a format this toolkit does not read, a pickle that
            would run code or build other objects than tensors and plain containers (refused
            before anything of it runs), or NaN / inf weights.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint file (expected last.pt or best.pt of a run folder).")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "Weights only load failed" not in str(err):
            raise ValueError(f"{path}: not a readable torch checkpoint ({str(err).splitlines()[0]}).") from None
        raise ValueError(f"{path}: refused: loading it would call {_refused_global(err)}; an LCPS checkpoint "
                         f"holds only tensors and plain containers (read with torch.load(weights_only=True)), so "
                         f"this file is not one. Do not load it with weights_only=False unless you wrote it "
                         f"yourself.") from None
    except Exception as err:  # torch raises several types for a corrupt or foreign file
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"{path}: not a readable torch checkpoint ({first}).") from None
    if isinstance(state, dict) and state.get("format") == 1 and "model" in state:
        raise ValueError(f"{path}: an LCPS checkpoint of format 1, with the old BEV heads (center_head / offset_head "
                         f"/ fog_head as small conv stacks on one shared z-max, FOG with 1 logit); this toolkit's "
                         f"network has the official instance side (format {CHECKPOINT_FORMAT}: center_decoder + BEV "
                         f"U-Net, offset_decoder, fog_decoder, 2-class FOG). Retrain with this version: format-1 files are "
                         f"not read, not even by --init-from.")
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or "model" not in state:
        raise ValueError(f"{path}: not an LCPS checkpoint of format {CHECKPOINT_FORMAT} (written by `lcps-train`).")
    if not isinstance(state["model"], dict):
        raise ValueError(f"{path}: its 'model' entry is a {type(state['model']).__name__}, not a state dict of "
                         f"tensors; not an LCPS checkpoint (written by `lcps-train`).")
    check_finite_weights(state["model"], str(path), "the run that wrote it diverged; use an earlier checkpoint.")
    return state


def _refused_global(err: pickle.UnpicklingError) -> str:
    """The function or class a refused pickle names (from torch's weights-only message), for one line."""
    found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(err))
    if found:
        return f"{found.group(1)!r}, which is not a tensor or a plain container"
    first = next((line.strip() for line in str(err).splitlines() if "WeightsUnpickler error" in line), "")
    return f"something other than tensors and plain containers ({first or type(err).__name__})"


def rng_state() -> dict[str, Any]:
    """Torch CPU (and CUDA, when present) global RNG states (for modules that draw from them)."""
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of ``rng_state`` (CUDA states only where CUDA is available)."""
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Inverse of ``dataclasses.asdict(ModelConfig)`` (``ModelConfig.from_dict``, with the checkpoint named
    in the error)."""
    try:
        return ModelConfig.from_dict(data)
    except ValueError as err:
        raise ValueError(f"model config does not fit this toolkit's ModelConfig ({err}); the checkpoint was written "
                         "by another version") from None


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the network of a checkpoint in eval mode.

    Returns:
        (LCPSNet on ``device``, the checkpoint dict).
    """
    state = load_checkpoint(path, map_location="cpu")
    try:
        cfg = model_config_from_dict(state["model_config"])
        net = LCPSNet(cfg)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: the checkpoint's model config does not fit this toolkit "
                         f"({str(exc).splitlines()[0]}); was it written by this version of `lcps-train`?") from None
    missing, unexpected, mismatched = state_dict_mismatch(net, state["model"])
    if missing or unexpected or mismatched:
        raise ValueError(f"{path}: the weights do not fit the network its config describes: "
                         + "; ".join(f"{what}: {', '.join(keys[:6])}{' ...' if len(keys) > 6 else ''}"
                                     for what, keys in (("missing", missing), ("unexpected", unexpected),
                                                        ("shape mismatch", mismatched)) if keys))
    net.load_state_dict(state["model"])
    return net.to(device).eval(), state


def state_dict_mismatch(net: nn.Module, state: dict[str, Any]) -> tuple[list[str], list[str], list[str]]:
    """(missing keys, unexpected keys, 'key (theirs) vs (ours)' shape mismatches) of ``state`` for ``net``."""
    ours = net.state_dict()
    missing = [k for k in ours if k not in state]
    unexpected = [k for k in state if k not in ours]
    mismatched = [f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}" for k, v in ours.items()
                  if k in state and hasattr(state[k], "shape") and tuple(state[k].shape) != tuple(v.shape)]
    return missing, unexpected, mismatched


def unwrap(net: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper (or ``net`` itself)."""
    return net.module if hasattr(net, "module") else net
