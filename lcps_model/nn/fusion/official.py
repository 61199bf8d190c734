"""The official LCPS fusion semantics, applied per frame (the official-compatible presets;
docs/official-checkpoints.md). The toolkit's default fusion (``sara.py``, ``pvp.py``) corrects them.

* One pair per point: of the cameras that see a point, the last in the camera order wins
  (nuScenes CAM_FRONT, CAM_FRONT_RIGHT, CAM_FRONT_LEFT, CAM_BACK, CAM_BACK_LEFT, CAM_BACK_RIGHT;
  SemanticKITTI image_2, image_3).
* SARA: CAM = Theta (detached) x F over every pixel of every camera of the frame, ONE min-max
  normalisation over all classes, cameras and pixels of the frame; the region feature of class c
  is the mean over the frame's pixels (all cameras) with cam_c > tau of cam_c(x) F(x) (0 if none);
  a point's class is the argmax over all classes, noise included.
* PVP: the query is theta_im (the fused voxel's own feature), the keys and values the 27
  neighbours (v + s) mod (R, P, Z) on every axis (rho and z wrap as well as phi) among the frame's
  fused voxels, a missing neighbour a zero vector that stays in the softmax; the output is
  theta_p + theta_im + Attn at fused voxels and theta_p elsewhere.

The official batch-wide pooling and the PVP batch-index bug are not reproduced: every result of a
frame depends only on that frame (at batch size 1 the official code computes the same).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from lcps_model.nn.fusion.fused_pairs import CameraSlots
from lcps_model.nn.fusion.neighbors import neighbor_offsets, voxel_keys
from lcps_model.nn.fusion.pvp import PVP

_QUERY_CHUNK = 4096


def last_camera_pairs(slots: CameraSlots) -> CameraSlots:
    """``slots`` with one pair per point: the pair of the highest camera slot that sees it.

    Returns:
        A new :class:`CameraSlots` with the kept pairs in point order; ``pair_keep`` marks the kept
        input pairs.
    """
    camera = slots.slot_camera[slots.pair_slot]  # (P',)
    if camera.numel() == 0:
        return slots
    best = torch.full((int(slots.pair_point.max()) + 1,), -1, dtype=camera.dtype, device=camera.device)
    best.scatter_reduce_(0, slots.pair_point, camera, "amax")
    keep = camera == best[slots.pair_point]
    pair_keep = slots.pair_keep.clone()
    pair_keep[slots.pair_keep.nonzero().squeeze(1)[~keep]] = False
    rows = keep.nonzero().squeeze(1)
    rows = rows[torch.argsort(slots.pair_point[rows], stable=True)]  # point order, as the official seen points
    return CameraSlots(slot_frame=slots.slot_frame, slot_camera=slots.slot_camera, slot_size=slots.slot_size,
                       pair_keep=pair_keep, pair_slot=slots.pair_slot[rows], pair_point=slots.pair_point[rows],
                       pair_uv=slots.pair_uv[rows], dropped_pairs=slots.dropped_pairs)


def official_sara(theta: Tensor, maps: Tensor, slot_frame: Tensor, pair_slot: Tensor, pixel: Tensor,
                  tau: float) -> tuple[Tensor, Tensor]:
    """Official SARA per frame (module docstring).

    Args:
        theta: (M, C) pixel classifier weight (rows in this toolkit's class order).
        maps: (S, C, h, w) float image features of the valid camera slots.
        slot_frame: (S,) int64 frame of each slot.
        pair_slot: (P,) int64 slot of each pair; pixel: (P, C) its sampled image feature.
        tau: the CAM gate (0.7).

    Returns:
        (pair_logits (P, M) float, pair_region (P, C) float).
    """
    s_n, c_n, h, w = maps.shape
    logits = pixel @ theta.t()  # (P, M)
    flat = maps.reshape(s_n, c_n, h * w)
    cam = torch.matmul(theta.detach(), flat)  # (S, M, hw): Theta used detached, as the official .data
    frames, frame_of_slot = torch.unique(slot_frame, return_inverse=True)
    per_slot_max = cam.amax(dim=(1, 2))
    per_slot_min = cam.amin(dim=(1, 2))
    f_max = per_slot_max.new_full((frames.shape[0],), -math.inf).scatter_reduce(0, frame_of_slot, per_slot_max, "amax")
    f_min = per_slot_min.new_full((frames.shape[0],), math.inf).scatter_reduce(0, frame_of_slot, per_slot_min, "amin")
    low = f_min[frame_of_slot][:, None, None]
    span = (f_max - f_min)[frame_of_slot][:, None, None].clamp_min(torch.finfo(cam.dtype).tiny)
    norm = (cam - low) / span  # (S, M, hw)
    keep = norm > tau
    weight = torch.where(keep, norm, torch.zeros((), dtype=norm.dtype, device=norm.device))
    summed = torch.bmm(weight, flat.transpose(1, 2))  # (S, M, C)
    frame_sum = summed.new_zeros((frames.shape[0], *summed.shape[1:])).index_add_(0, frame_of_slot, summed)
    count = keep.sum(dim=2).to(summed.dtype)  # (S, M)
    frame_count = count.new_zeros((frames.shape[0], count.shape[1])).index_add_(0, frame_of_slot, count)
    region = frame_sum / frame_count.clamp_min(1.0)[:, :, None]  # (F, M, C), 0 where no pixel passes
    pair_class = logits.detach().argmax(dim=1)  # every class, noise (row 0) included
    return logits, region[frame_of_slot[pair_slot], pair_class]


def official_neighbor_table(indices: Tensor, grid_shape: tuple[int, int, int]) -> Tensor:
    """(U, 27) row in ``indices`` of the neighbour ``(v + s) mod (R, P, Z)`` of each fused voxel, -1 if none.

    Args:
        indices: (U, 4) int [b, r, p, z] fused voxels, each cell once; the batch index is kept
            (per frame), every spatial axis wraps (the official ``mod``).
        grid_shape: (R, P, Z).

    Shifts are in the official order, lexicographic over {-1, 0, 1}^3 with dz fastest.
    """
    r_n, p_n, z_n = grid_shape
    keys = voxel_keys(indices, grid_shape)
    sorted_keys, order = torch.sort(keys)
    table = torch.full((indices.shape[0], 27), -1, dtype=torch.int64, device=indices.device)
    if indices.shape[0] == 0:
        return table
    c = indices.long()
    for slot, (dr, dp, dz) in enumerate(neighbor_offsets().tolist()):
        shifted = torch.stack((c[:, 0], torch.remainder(c[:, 1] + dr, r_n), torch.remainder(c[:, 2] + dp, p_n),
                               torch.remainder(c[:, 3] + dz, z_n)), dim=1)
        key = voxel_keys(shifted, grid_shape)
        pos = torch.searchsorted(sorted_keys, key).clamp_(max=keys.shape[0] - 1)
        table[:, slot] = torch.where(sorted_keys[pos] == key, order[pos], -1)
    return table


def official_pvp(pvp: PVP, theta_p: Tensor, theta_im: Tensor, im_rows: Tensor, im_indices: Tensor,
                 grid_shape: tuple[int, int, int]) -> Tensor:
    """Official PVP per frame (module docstring) with the weights of ``pvp``.

    Args:
        pvp: the PVP module (q / k / v / out projections of ``nn.MultiheadAttention``, key bias inert).
        theta_p: (V, C) cylinder-stream voxel features.
        theta_im: (U, C) fused voxel features; im_rows: (U,) their rows in ``theta_p``;
        im_indices: (U, 4) their cells.
        grid_shape: (R, P, Z).

    Returns:
        (V, C): theta_p + theta_im + Attn at the fused voxels, theta_p elsewhere.
    """
    table = official_neighbor_table(im_indices, grid_shape)
    heads, d = pvp.heads, pvp.head_dim
    zero = theta_im.new_zeros((1, theta_im.shape[1]))
    keys_all = torch.cat((theta_im, zero))  # row U = the zero vector of a missing neighbour
    out = []
    for start in range(0, theta_im.shape[0], _QUERY_CHUNK):
        x = theta_im[start:start + _QUERY_CHUNK]
        rows = table[start:start + _QUERY_CHUNK]
        y = keys_all[torch.where(rows >= 0, rows, theta_im.shape[0])]  # (Q, 27, C)
        q = pvp.q_proj(x).view(-1, 1, heads, d)
        k = pvp.k_proj(y).view(y.shape[0], 27, heads, d)  # no key bias: it cancels in the softmax
        v = pvp.v_proj(y).view(y.shape[0], 27, heads, d)
        w = torch.softmax((q * k).sum(-1) / math.sqrt(d), dim=1)  # (Q, 27, H)
        w = F.dropout(w, pvp.attn_dropout, pvp.training)  # nn.MultiheadAttention's attention dropout
        att = (w[..., None] * v).sum(1).reshape(x.shape[0], -1)  # (Q, C)
        out.append(pvp.out_proj(att))
    attn = torch.cat(out) if out else theta_im
    # Out-of-place adds, in the official order: theta_p + theta_im, then + Attn.
    return theta_p.index_add(0, im_rows, theta_im).index_add(0, im_rows, attn)
