"""Activation checkpointing of the network's large blocks (docs/training.md, Activation checkpointing).

``ModelConfig.checkpoint_activations``:

* "none": every activation is kept for backward;
* "trunk": each Cylinder3D block (context, four down, four up, reconstruction) is recomputed in
  backward instead of keeping its activations;
* "all": also the three instance decoders and the BEV U-Net centre head.

Blocks run under ``torch.utils.checkpoint.checkpoint(use_reentrant=False)`` in training with grad
enabled only (eval and ``torch.no_grad`` run them plainly). torch stashes the CPU RNG state (and the
CUDA RNG state of the devices of the tensor arguments; the feature tensors are passed as arguments
for this) before the first pass and restores it for the recomputation, so DropBlock in the BEV
U-Net draws the same mask twice, and the gradients equal those of the plain run. The autocast state
is restored as well.

Sparse blocks: the recomputation is handed the rulebooks the first pass built (the same pairs), so
a checkpointed block costs its convolutions twice, not its rulebooks.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from lcps_model.nn.sparse import SparseConvTensor

CHECKPOINT_MODES = ("none", "trunk", "all")


def checkpoint_active(module: torch.nn.Module) -> bool:
    """Whether a checkpointed block of ``module`` recomputes now: training mode with grad enabled."""
    return module.training and torch.is_grad_enabled()


def checkpoint_dense(fn: Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """``fn(x)`` with its activations recomputed in backward (a dense block such as the BEV U-Net)."""
    return checkpoint(fn, x, use_reentrant=False)


def checkpoint_sparse(block: Callable[..., Any], *inputs: Any) -> Any:
    """``block(*inputs)`` with its activations recomputed in backward.

    Args:
        block: a module over :class:`SparseConvTensor` arguments (or dataclasses of them, such as
            ``TrunkFeatures``), returning any structure of them.
        inputs: its arguments.

    Returns:
        What ``block(*inputs)`` returns (the first pass's objects; only the saved activations are
        dropped and rebuilt).
    """
    sparse = _sparse_leaves(inputs)
    first_pass: dict = {}

    def run(*features: Tensor) -> Any:
        # Same sites, the recomputed feature rows; on the recomputation the first pass's rulebooks too.
        swap = {id(t): _with(t, f, first_pass) for t, f in zip(sparse, features)}
        out = block(*(_map_sparse(a, lambda t: swap[id(t)]) for a in inputs))
        if not first_pass:
            for t in _sparse_leaves((out,)):
                first_pass.update(t.indice_dict)
        return out

    return checkpoint(run, *(t.features for t in sparse), use_reentrant=False)


def _with(t: SparseConvTensor, features: Tensor, extra: dict) -> SparseConvTensor:
    return SparseConvTensor._trusted(features, t.indices, t.spatial_shape, t.batch_size,
                                     {**extra, **t.indice_dict} if extra else t.indice_dict)


def _sparse_leaves(values: tuple) -> list[SparseConvTensor]:
    found: list[SparseConvTensor] = []
    for v in values:
        _map_sparse(v, lambda t: found.append(t) or t)
    unique = {id(t): t for t in found}
    return list(unique.values())


def _map_sparse(value: Any, fn: Callable[[SparseConvTensor], SparseConvTensor]) -> Any:
    if isinstance(value, SparseConvTensor):
        return fn(value)
    if isinstance(value, tuple):
        return tuple(_map_sparse(v, fn) for v in value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.replace(value, **{f.name: _map_sparse(getattr(value, f.name), fn)
                                             for f in dataclasses.fields(value)})
    return value
