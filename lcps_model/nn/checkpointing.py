"""Activation checkpointing of the network's large blocks (docs/training.md, Activation checkpointing).

``ModelConfig.checkpoint_activations``:

* "none": every activation is kept for backward;
* "trunk": each Cylinder3D block (context, four down, four up, reconstruction) is recomputed in
  backward instead of keeping its activations;
* "all": also the three instance decoders, the BEV U-Net centre head and, in fused models, the
  image branch (the ResNet-18 stem and each residual block, the SPP and each ladder step: at
  nuScenes size its activations, twelve 640 x 360 images at stride 2, rival the BEV U-Net's).

Blocks run under ``torch.utils.checkpoint.checkpoint(use_reentrant=False)`` in training with grad
enabled only (eval and ``torch.no_grad`` run them plainly). torch stashes the CPU RNG state (and the
CUDA RNG state of the devices of the tensor arguments; the feature tensors are passed as arguments
for this) before the first pass and restores it for the recomputation, so DropBlock in the BEV
U-Net draws the same mask twice, and the gradients equal those of the plain run. The autocast state
is restored as well. PVP's attention dropout lies outside every checkpointed block; its own
autograd Function recomputes its chunks in backward from the saved keep mask, not from the RNG.

BatchNorm: the recomputation runs each BatchNorm of the block again in training mode, which would
update its running statistics a second time; it runs with momentum 0 instead (the same batch
statistics normalise, the running statistics are updated once, as in the plain run).

Sparse blocks: the recomputation is handed the rulebooks the first pass built (the same pairs), so
a checkpointed block costs its convolutions twice, not its rulebooks.
"""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager, nullcontext
from typing import Any, Callable, Iterator

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from lcps_model.nn.sparse import SparseConvTensor

CHECKPOINT_MODES = ("none", "trunk", "all")


def checkpoint_active(module: torch.nn.Module) -> bool:
    """Whether a checkpointed block of ``module`` recomputes now: training mode with grad enabled."""
    return module.training and torch.is_grad_enabled()


def checkpoint_dense(block: torch.nn.Module, *inputs: Tensor,
                     fn: Callable[..., Tensor] | None = None) -> Tensor:
    """``block(*inputs)`` (or ``fn(*inputs)``, a function of ``block``'s modules) with its
    activations recomputed in backward: a dense block such as the BEV U-Net."""
    return checkpoint(block if fn is None else fn, *inputs, use_reentrant=False,
                      context_fn=_recompute_context(block))


def _recompute_context(block: Any) -> Callable[[], tuple]:
    def context_fn() -> tuple:
        return nullcontext(), _running_stats_off(block)
    return context_fn


@contextmanager
def _running_stats_off(block: Any) -> Iterator[None]:
    # Momentum 0 leaves the running statistics exactly as they are (r * 1 + m * 0) while BatchNorm
    # saves the same tensors for backward as in the first pass (the checkpoint checks that);
    # num_batches_tracked is put back.
    norms = [m for m in block.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
             and m.track_running_stats] if isinstance(block, torch.nn.Module) else []
    saved = [(m.momentum, None if m.num_batches_tracked is None else m.num_batches_tracked.clone()) for m in norms]
    for m in norms:
        m.momentum = 0.0
    try:
        yield
    finally:
        for m, (momentum, tracked) in zip(norms, saved):
            m.momentum = momentum
            if tracked is not None:
                m.num_batches_tracked.copy_(tracked)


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

    return checkpoint(run, *(t.features for t in sparse), use_reentrant=False, context_fn=_recompute_context(block))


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
