"""Gather-GEMM-scatter sparse convolution as a custom autograd Function.

Forward, per kernel offset ``k``: ``out.index_add_(0, out_idx_k, features[in_idx_k] @ W_k)``.
Backward recomputes the gathers instead of keeping the per-offset products, so memory held for
backward is the inputs, the weight and the index lists only.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch.autograd.function import once_differentiable

from lcps_model.sparse.rulebook import Rulebook


class _GatherGemmScatter(torch.autograd.Function):
    """``weight_oki`` is the spconv weight viewed as (C_out, K, C_in): offset k's matrix is the
    strided view ``weight_oki[:, k, :]``, which BLAS takes without copying the weight."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, weight_oki: torch.Tensor, in_idx: torch.Tensor,
                out_idx: torch.Tensor, counts: tuple[int, ...], center: Optional[int],
                n_out: int) -> torch.Tensor:
        ctx.save_for_backward(features, weight_oki, in_idx, out_idx)
        ctx.counts = counts
        ctx.center = center
        if center is not None:
            out = torch.mm(features, weight_oki[:, center, :].t())
        else:
            out = features.new_zeros((n_out, weight_oki.shape[0]))
        start = 0
        for k, count in enumerate(counts):
            if count == 0:
                continue
            rows_in = in_idx[start:start + count]
            rows_out = out_idx[start:start + count]
            start += count
            out.index_add_(0, rows_out, torch.mm(features.index_select(0, rows_in), weight_oki[:, k, :].t()))
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        features, weight_oki, in_idx, out_idx = ctx.saved_tensors
        need_f, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_out = grad_out.contiguous()
        grad_f = grad_w = None
        center = ctx.center
        if need_f:
            if center is not None:
                grad_f = torch.mm(grad_out, weight_oki[:, center, :])
            else:
                grad_f = torch.zeros_like(features)
        if need_w:
            grad_w = torch.zeros_like(weight_oki)
            if center is not None:
                grad_w[:, center, :] = torch.mm(grad_out.t(), features)
        start = 0
        for k, count in enumerate(ctx.counts):
            if count == 0:
                continue
            rows_in = in_idx[start:start + count]
            rows_out = out_idx[start:start + count]
            start += count
            g = grad_out.index_select(0, rows_out)
            if need_w:
                grad_w[:, k, :] = torch.mm(g.t(), features.index_select(0, rows_in))
            if need_f:
                grad_f.index_add_(0, rows_in, torch.mm(g, weight_oki[:, k, :]))
        return grad_f, grad_w, None, None, None, None, None


def sparse_conv_features(features: torch.Tensor, weight: torch.Tensor, rulebook: Rulebook,
                         n_out: int) -> torch.Tensor:
    """Apply one sparse convolution to feature rows (no bias).

    Args:
        features: (N_in, C_in) float32/float64, rows aligned with the rulebook's input sites.
        weight: (C_out, k0, k1, k2, C_in) spconv 2.x layout, same dtype/device as ``features``.
        rulebook: pairs of this convolution (already transposed for inverse convs).
        n_out: number of output sites.

    Returns:
        (n_out, C_out) features of the output sites; differentiable w.r.t. features and weight.
    """
    c_out, c_in = weight.shape[0], weight.shape[-1]
    weight_oki = weight.contiguous().view(c_out, -1, c_in)
    return _GatherGemmScatter.apply(features.contiguous(), weight_oki, rulebook.in_idx,
                                    rulebook.out_idx, rulebook.counts, rulebook.center, n_out)
