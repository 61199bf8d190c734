"""Gather-GEMM-scatter sparse convolution as a custom autograd Function.

Forward, per kernel offset ``k``: ``out.index_add_(0, out_idx_k, features[in_idx_k] @ W_k)``.
Backward recomputes the gathers instead of keeping the per-offset products, so memory held for
backward is the inputs, the weight and the index lists only.

Speed (the GEMMs are ~80 % of a training step on CPU): every per-offset GEMM reads a contiguous
``W_k`` (the weight is re-laid out once per call, which costs one weight-sized copy instead of a
strided operand in every GEMM), and the gathers and products of all offsets go into two buffers
allocated once per call (``index_select(out=)``, ``mm(out=)``), so no offset pays for allocating
and page-faulting fresh memory. The weight gradient of every offset is written by ``mm(out=)``
into one (K, C_in, C_out) buffer, transposed into the spconv layout once at the end.

Low precision (bf16 / fp16 operands, the caller casts them under autocast): the GEMMs run in the
operands' dtype, but every scatter (``index_add_``) accumulates into a float32 buffer, since up to 27
offsets add into one row and half-precision sums lose the small terms; the result is cast back to
the operands' dtype once. Autocast is off inside, so it does not re-cast the operands of the GEMMs.

Forward and backward run inside ``record_function("lcps_sparse_conv@D0xD1xD2")`` (the input grid),
so a torch profile attributes their time to the level (``benchmarks/train_bench.py`` reads it).
"""

from __future__ import annotations

from typing import Optional

import torch
from torch.autograd.function import once_differentiable
from torch.profiler import record_function

from lcps_model.nn.sparse.rulebook import Rulebook


def _offset_slices(counts: tuple[int, ...]) -> list[tuple[int, int, int]]:
    """(offset, start, count) of every offset with pairs, in offset order."""
    out, start = [], 0
    for k, count in enumerate(counts):
        if count:
            out.append((k, start, count))
        start += count
    return out


class _GatherGemmScatter(torch.autograd.Function):
    """``weight_oki`` is the spconv weight viewed as (C_out, K, C_in)."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, weight_oki: torch.Tensor, in_idx: torch.Tensor,
                out_idx: torch.Tensor, counts: tuple[int, ...], center: Optional[int],
                n_out: int, label: str) -> torch.Tensor:
        ctx.save_for_backward(features, weight_oki, in_idx, out_idx)
        ctx.counts = counts
        ctx.center = center
        ctx.label = label
        with record_function(label), torch.autocast(features.device.type, enabled=False):
            return _forward(features, weight_oki, in_idx, out_idx, counts, center, n_out)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        with record_function(ctx.label), torch.autocast(grad_out.device.type, enabled=False):
            grads = _backward(ctx, grad_out)
        return (*grads, None, None, None, None, None, None)


def _forward(features: torch.Tensor, weight_oki: torch.Tensor, in_idx: torch.Tensor, out_idx: torch.Tensor,
         counts: tuple[int, ...], center: Optional[int], n_out: int) -> torch.Tensor:
    """Output features (n_out, C_out); see the module docstring."""
    w_kio = weight_oki.permute(1, 2, 0).contiguous()  # (K, C_in, C_out): W_k contiguous
    acc = _accumulation_dtype(features.dtype)
    if center is not None:
        out = torch.mm(features, w_kio[center]).to(acc)
    else:
        out = features.new_zeros((n_out, weight_oki.shape[0]), dtype=acc)
    slices = _offset_slices(counts)
    if not slices:
        return out.to(features.dtype)
    most = max(c for _, _, c in slices)
    gathered = features.new_empty((most, features.shape[1]))
    product = features.new_empty((most, weight_oki.shape[0]))
    for k, start, count in slices:
        g = gathered[:count]
        p = product[:count]
        torch.index_select(features, 0, in_idx[start:start + count], out=g)
        torch.mm(g, w_kio[k], out=p)
        out.index_add_(0, out_idx[start:start + count], p.to(acc))
    return out.to(features.dtype)


def _accumulation_dtype(dtype: torch.dtype) -> torch.dtype:
    """float32 for half-precision operands (see the module docstring), else the operands' dtype."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _backward(ctx, grad_out: torch.Tensor) -> tuple[Optional[torch.Tensor], Optional[torch.Tensor]]:
    """(grad of features, grad of weight_oki), each None when not needed."""
    features, weight_oki, in_idx, out_idx = ctx.saved_tensors
    need_f, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
    grad_out = grad_out.contiguous()
    c_out, n_off, c_in = weight_oki.shape
    center = ctx.center
    slices = _offset_slices(ctx.counts)
    grad_f = grad_w_kio = w_koi = None
    acc = _accumulation_dtype(features.dtype)
    if grad_out.dtype != features.dtype:  # autograd may hand a float32 gradient to a bf16 output
        grad_out = grad_out.to(features.dtype)
    if need_f:
        w_koi = weight_oki.transpose(0, 1).contiguous()  # (K, C_out, C_in): W_k^T contiguous
        grad_f = torch.mm(grad_out, w_koi[center]).to(acc) if center is not None else \
            torch.zeros_like(features, dtype=acc)
    if need_w:
        grad_w_kio = features.new_empty((n_off, c_in, c_out))
        done = {k for k, _, _ in slices}
        if center is not None:
            torch.mm(features.t(), grad_out, out=grad_w_kio[center])
            done.add(center)
        for k in range(n_off):
            if k not in done:
                grad_w_kio[k].zero_()
    if slices and (need_f or need_w):
        most = max(c for _, _, c in slices)
        g_buf = grad_out.new_empty((most, c_out))
        f_buf = features.new_empty((most, c_in)) if need_w else None
        p_buf = features.new_empty((most, c_in)) if need_f else None
        for k, start, count in slices:
            rows_in = in_idx[start:start + count]
            g = g_buf[:count]
            torch.index_select(grad_out, 0, out_idx[start:start + count], out=g)
            if need_w:
                f = f_buf[:count]
                torch.index_select(features, 0, rows_in, out=f)
                torch.mm(f.t(), g, out=grad_w_kio[k])
            if need_f:
                p = p_buf[:count]
                torch.mm(g, w_koi[k], out=p)
                grad_f.index_add_(0, rows_in, p.to(acc))
    grad_w = grad_w_kio.permute(2, 0, 1).contiguous() if need_w else None
    return None if grad_f is None else grad_f.to(features.dtype), grad_w


def sparse_conv_features(features: torch.Tensor, weight: torch.Tensor, rulebook: Rulebook,
                         n_out: int) -> torch.Tensor:
    """Apply one sparse convolution to feature rows (no bias).

    Args:
        features: (N_in, C_in) float32/float64 (or bfloat16/float16 under autocast), rows aligned with the rulebook's input sites.
        weight: (C_out, k0, k1, k2, C_in) spconv 2.x layout, same dtype/device as ``features``.
        rulebook: pairs of this convolution (already transposed for inverse convs).
        n_out: number of output sites.

    Returns:
        (n_out, C_out) features of the output sites; differentiable w.r.t. features and weight.
    """
    c_out, c_in = weight.shape[0], weight.shape[-1]
    weight_oki = weight.contiguous().view(c_out, -1, c_in)
    label = "lcps_sparse_conv@" + "x".join(str(d) for d in rulebook.spatial_shape)
    return _GatherGemmScatter.apply(features.contiguous(), weight_oki, rulebook.in_idx,
                                    rulebook.out_idx, rulebook.counts, rulebook.center, n_out, label)
