"""Point-to-Voxel feature Propagation (PVP, paper §3.4, SPEC §5): local attention from LiDAR voxels
to the fused (camera-seen) voxels of their 3 x 3 x 3 neighbourhood.

Each LiDAR voxel ``i`` (query) attends to the fused voxels ``j`` among its 27 neighbours
(``neighbors.neighbor_table``: same sample, phi wraps, rho / z do not). Only existing
(query, key) pairs are materialised, as a compact pair list; the softmax runs per query segment
(scatter ``amax`` + ``index_add``), so missing neighbours are masked out, not zero vectors
(SPEC §11 defects 1, 2).

Memory: the neighbour search holds a (V, 27) int64 table; the pair list has E <= 27 V pairs.
Forward and backward run in chunks of ``chunk_pairs`` pairs through a custom autograd function
that keeps only q, k, v and its output (O((V + U) C) floats), the two int64 pair columns and the
(E, heads) softmax weights; per-pair (chunk, C) gathers live one chunk at a time. Peak extra
memory is O((V + U) C + 27 V + E (heads + 2) + chunk_pairs C) elements: never O(V^2), never O(E C).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from lcps_model.fusion.neighbors import check_grid_shape, check_voxel_indices, neighbor_table

DEFAULT_CHUNK_PAIRS = 1 << 12


class _PairAttention(torch.autograd.Function):
    """Multi-head softmax attention over a compact (query, key) pair list, chunked."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, pair_q: Tensor, pair_k: Tensor,
                scale: float, chunk: int) -> Tensor:
        num_q, heads, head_dim = q.shape
        num_pairs = pair_q.shape[0]
        logits = q.new_empty((num_pairs, heads))
        for s in range(0, num_pairs, chunk):
            pq, pk = pair_q[s:s + chunk], pair_k[s:s + chunk]
            logits[s:s + chunk] = (q[pq] * k[pk]).sum(-1)  # (c, H)
        logits.mul_(scale)
        index = pair_q[:, None].expand(num_pairs, heads)
        seg_max = q.new_full((num_q, heads), -math.inf).scatter_reduce_(0, index, logits, "amax")
        # Every segment's max term is exp(0) = 1, so each denominator is >= 1: no 0 / 0.
        weights = logits.sub_(seg_max[pair_q]).exp_()
        denom = q.new_zeros((num_q, heads)).index_add_(0, pair_q, weights)
        weights.div_(denom[pair_q])
        out = q.new_zeros((num_q, heads, head_dim))
        for s in range(0, num_pairs, chunk):
            pq, pk = pair_q[s:s + chunk], pair_k[s:s + chunk]
            out.index_add_(0, pq, weights[s:s + chunk, :, None] * v[pk])
        ctx.save_for_backward(q, k, v, pair_q, pair_k, weights, out)
        ctx.scale, ctx.chunk = scale, chunk
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor):
        q, k, v, pair_q, pair_k, weights, out = ctx.saved_tensors
        scale, chunk = ctx.scale, ctx.chunk
        grad_out = grad_out.contiguous()
        # Softmax backward: dlogit_e = w_e (dw_e - sum_e' w_e' dw_e') and sum_e' w_e' dw_e' = <dO, O>.
        delta = (grad_out * out).sum(-1)  # (V, H)
        dq, dk, dv = torch.zeros_like(q), torch.zeros_like(k), torch.zeros_like(v)
        for s in range(0, pair_q.shape[0], chunk):
            pq, pk = pair_q[s:s + chunk], pair_k[s:s + chunk]
            w = weights[s:s + chunk]
            go = grad_out[pq]  # (c, H, d)
            dv.index_add_(0, pk, w[:, :, None] * go)
            dlogit = ((go * v[pk]).sum(-1) - delta[pq]).mul_(w).mul_(scale)  # (c, H)
            dq.index_add_(0, pq, dlogit[:, :, None] * k[pk])
            dk.index_add_(0, pk, dlogit[:, :, None] * q[pq])
        return dq, dk, dv, None, None, None, None


def pair_attention(q: Tensor, k: Tensor, v: Tensor, pair_q: Tensor, pair_k: Tensor,
                   scale: float, chunk_pairs: int = DEFAULT_CHUNK_PAIRS) -> Tensor:
    """Softmax attention of each query over its own keys, given as a pair list.

    Args:
        q: (V, H, d) float queries.
        k: (U, H, d) float keys; v: (U, H, d) float values (same dtype / device).
        pair_q: (E,) int64 query row of each pair; pair_k: (E,) int64 key row of each pair.
            A (query, key) pair should appear at most once.
        scale: logit scale, e.g. ``1 / sqrt(d)``.
        chunk_pairs: pairs per chunk (bounds the (chunk, H, d) temporaries).

    Returns:
        (V, H, d) ``sum_e softmax_e(scale <q, k>) v`` per query and head; exactly 0 for a query
        with no pair. Differentiable in q, k, v (first order).
    """
    return _PairAttention.apply(q, k, v, pair_q, pair_k, float(scale), int(chunk_pairs))


class PVP(nn.Module):
    """Point-to-Voxel feature Propagation.

    ``out = theta_p + W_o MHA(W_q theta_p, W_k theta_im, W_v theta_im)`` where each LiDAR voxel
    attends only to the fused voxels of its 3 x 3 x 3 neighbourhood, ``heads`` heads of width
    ``d = dim // heads``, logits ``QK^T / sqrt(d)`` (the ``nn.MultiheadAttention`` convention).
    Projections: ``q_proj``, ``k_proj``, ``v_proj``, ``out_proj``, each ``nn.Linear(dim, dim)``
    with bias. A voxel without fused neighbours gets exactly ``theta_p`` (the output projection and
    its bias are applied only to voxels that have at least one fused neighbour).
    """

    def __init__(self, dim: int = 128, heads: int = 2, chunk_pairs: int = DEFAULT_CHUNK_PAIRS):
        super().__init__()
        if dim <= 0 or heads <= 0 or dim % heads:
            raise ValueError(f"PVP needs dim divisible by heads (both positive), got dim={dim}, heads={heads}")
        if chunk_pairs <= 0:
            raise ValueError(f"chunk_pairs must be positive, got {chunk_pairs}")
        self.dim, self.heads, self.head_dim = dim, heads, dim // heads
        self.chunk_pairs = chunk_pairs
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)

    def forward(self, theta_p: Tensor, p_indices: Tensor, theta_im: Tensor, im_indices: Tensor,
                grid_shape: Sequence[int]) -> Tensor:
        """Propagate fused voxel features to all LiDAR voxels.

        Args:
            theta_p: (V, dim) float LiDAR (cylinder stream) features of all occupied voxels.
            p_indices: (V, 4) integer ``[batch, r, p, z]`` cells of ``theta_p``.
            theta_im: (U, dim) float fused voxel features (scatter-max of fused pair features).
            im_indices: (U, 4) integer ``[batch, r, p, z]`` cells of ``theta_im``, each cell once.
            grid_shape: ``(R, P, Z)`` cells of the cylindrical grid.

        Returns:
            (V, dim) features, rows as ``theta_p``; a row's value depends only on the voxels of
            its own batch sample.

        Raises:
            ValueError: on mismatched shapes, dtypes or devices, or invalid indices.
        """
        shape = check_grid_shape(grid_shape)
        self._check_features("theta_p", theta_p, p_indices)
        self._check_features("theta_im", theta_im, im_indices)
        if theta_im.dtype != theta_p.dtype or theta_im.device != theta_p.device:
            raise ValueError(
                f"theta_im ({theta_im.dtype}, {theta_im.device}) must match theta_p "
                f"({theta_p.dtype}, {theta_p.device})"
            )
        check_voxel_indices("p_indices", p_indices, shape)
        check_voxel_indices("im_indices", im_indices, shape)
        table = neighbor_table(p_indices, im_indices.to(p_indices.device), shape)  # (V, 27)
        pair_q, slot = (table >= 0).nonzero(as_tuple=True)  # row-major: sorted by query
        pair_k = table[pair_q, slot]
        del table, slot
        # Only the W voxels with at least one fused neighbour get an attention term; pair_q is
        # renumbered to those rows so no (V, C) tensor of zeros is built or saved.
        rows, pair_q = torch.unique_consecutive(pair_q, return_inverse=True)  # (W,), (E,)
        num_w, num_u = rows.shape[0], theta_im.shape[0]
        q = self.q_proj(theta_p[rows]).view(num_w, self.heads, self.head_dim)  # (W, H, d)
        k = self.k_proj(theta_im).view(num_u, self.heads, self.head_dim)  # (U, H, d)
        v = self.v_proj(theta_im).view(num_u, self.heads, self.head_dim)  # (U, H, d)
        att = pair_attention(q, k, v, pair_q, pair_k, 1.0 / math.sqrt(self.head_dim), self.chunk_pairs)
        att = self.out_proj(att.view(num_w, self.dim))  # (W, dim)
        return theta_p.index_add(0, rows, att)

    def _check_features(self, name: str, feats: Tensor, indices: Tensor) -> None:
        if feats.dim() != 2 or feats.shape[1] != self.dim:
            raise ValueError(f"{name} must be (N, {self.dim}) for PVP(dim={self.dim}), got {tuple(feats.shape)}")
        if not feats.dtype.is_floating_point:
            raise ValueError(f"{name} must be a float tensor, got {feats.dtype}")
        if indices.dim() != 2 or indices.shape[0] != feats.shape[0]:
            raise ValueError(
                f"{name} has {feats.shape[0]} rows but its indices have shape {tuple(indices.shape)}; "
                "expected one [batch, r, p, z] row per feature row"
            )
