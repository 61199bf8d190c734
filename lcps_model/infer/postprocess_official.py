"""The official LCPS panoptic post-processing, for the official-compatible presets
(``get_panoptic_segmentation(polar=True)`` and val.py's read-out; docs/official-checkpoints.md).

Where it differs from :mod:`lcps_model.infer.postprocess` (the toolkit's default):

1. top-k: with ``top_k`` or more candidate centres, only those strictly above the ``top_k``-th
   score are kept (at most ``top_k - 1``);
2. grouping: every BEV cell joins its nearest centre, with the phi difference wrapped by ``fmod``
   (which keeps the sign of the dividend), offsets measured from the cell's min corner;
3. an instance's class: argmax over the thing channels of the sum of its voxels' softmax
   probabilities (not a vote of its points), over the occupied voxels whose semantic is a thing
   class, whose cell has an id, and whose FOG argmax is foreground;
4. semantics: argmax over all classes, noise included (a noise prediction is void here);
5. a thing point without an instance is void.

Inputs are in this toolkit's class order (row 0 = ignore / noise); the official encoding (classes
1..C with C = noise, ``instance << 16 | class``) is used internally and returned for comparison.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from lcps_model.convert.official_keys import OFFSET_ORIGIN_SHIFT


def official_centers(center: Tensor, threshold: float = 0.1, kernel: int = 5, top_k: int = 100) -> Tensor:
    """Official ``find_instance_center(polar=True)``: (R, P) heatmap -> (K, 2) int64 [rho, phi] cells, row-major."""
    heat = F.threshold(center[None, None].float(), threshold, -1.0)
    pad = (kernel - 1) // 2
    pooled = F.max_pool2d(F.pad(heat, (pad, pad, 0, 0), mode="circular"), kernel_size=kernel, stride=1,
                          padding=(pad, 0))
    heat = torch.where(heat != pooled, torch.full_like(heat, -1.0), heat)[0, 0]
    found = torch.nonzero(heat > 0)
    if found.shape[0] < top_k:
        return found
    kth = torch.topk(heat.flatten(), top_k).values[-1]
    return torch.nonzero(heat > kth)


def official_group(centers: Tensor, offset: Tensor) -> Tensor:
    """Official ``group_pixels(polar=True)``: (R, P) int64 id of every cell (1 + nearest centre).

    Args:
        centers: (K, 2) int64, K >= 1.
        offset: (2, R, P) official offsets (from the cell's min corner), cells.
    """
    _, r_n, p_n = offset.shape
    rho = torch.arange(r_n, dtype=offset.dtype, device=offset.device)[:, None].expand(r_n, p_n)
    phi = torch.arange(p_n, dtype=offset.dtype, device=offset.device)[None, :].expand(r_n, p_n)
    loc = torch.stack((rho + offset[0], phi + offset[1]), dim=-1).reshape(1, -1, 2)  # (1, RP, 2)
    dist = centers.to(offset.dtype)[:, None, :] - loc  # (K, RP, 2)
    d_phi = torch.fmod(dist[..., 1] + p_n / 2, p_n) - p_n / 2  # the official wrap (fmod keeps the sign)
    dist = torch.sqrt(dist[..., 0] ** 2 + d_phi ** 2)
    return (dist.argmin(dim=0) + 1).reshape(r_n, p_n)


def official_frame_panoptic(voxel_logits: Tensor, voxel_indices: Tensor, point_voxel: Tensor, center: Tensor,
                            offset: Tensor, fog: Tensor | None, max_thing: int, threshold: float = 0.1,
                            kernel: int = 5, top_k: int = 100) -> Tensor:
    """Per-point official panoptic ids of ONE frame, after val.py's "thing without instance -> 0".

    Args:
        voxel_logits: (V, M) float semantic logits of the frame's voxels, this toolkit's class order.
        voxel_indices: (V, 4) int [b, r, p, z] of those voxels.
        point_voxel: (N,) int64 row in ``voxel_logits`` of each of the frame's points.
        center: (R, P) centre regression; offset: (2, R, P) this toolkit's offsets (cell centre);
        fog: (2, R, P) FOG logits or None (no FOG gate).
        max_thing: the largest thing class (nuScenes 10, SemanticKITTI 8).
        threshold, kernel, top_k: the official 0.1, 5, 100.

    Returns:
        (N,) int64 ``instance << 16 | class`` with the official classes 1..M (M = noise), 0 = void.
    """
    m = voxel_logits.shape[1]
    logits = voxel_logits[:, [*range(1, m), 0]]  # official order: classes 1..M-1, then noise
    semantic = logits.argmax(dim=1) + 1  # (V,) official class ids
    prob = torch.softmax(logits.float(), dim=1)
    centers = official_centers(center, threshold, kernel, top_k)
    cells = voxel_indices.long()
    r, p = cells[:, 1], cells[:, 2]
    panoptic = semantic.clone()
    is_thing = semantic <= max_thing
    if centers.shape[0] == 0:
        panoptic[is_thing] = 0
    else:
        ids = official_group(centers, offset.float() - OFFSET_ORIGIN_SHIFT)
        if fog is not None:
            ids = torch.where(fog.argmax(dim=0) == 0, torch.zeros_like(ids), ids)
        voxel_id = ids[r, p]
        mask = (voxel_id > 0) & is_thing
        if bool(mask.any()):
            sums = prob.new_zeros((int(voxel_id.max()) + 1, m)).index_add_(0, voxel_id[mask], prob[mask])
            cls = sums[:, :max_thing].argmax(dim=1) + 1
            panoptic[mask] = (voxel_id[mask] << 16) + cls[voxel_id[mask]]
        else:
            panoptic[is_thing] = 0
    point = panoptic[point_voxel]
    return torch.where((point > 0) & (point <= max_thing), torch.zeros_like(point), point)


def official_to_toolkit(panoptic: Tensor, num_classes: int) -> tuple[Tensor, Tensor]:
    """Official per-point ids -> (class (N,) int64 in this toolkit's order, 0 = void / noise; instance (N,) int64)."""
    cls = panoptic & 0xFFFF
    cls = torch.where(cls >= num_classes, torch.zeros_like(cls), cls)
    return cls, panoptic >> 16


def official_frame_from_output(out, b: int, rows: slice, thing_classes, threshold: float = 0.1, kernel: int = 5,
                               top_k: int = 100) -> tuple[Tensor, Tensor]:
    """(class (N_b,), instance (N_b,)) of frame ``b`` of a ``NetOutput`` by the official post-processing.

    Args:
        out: the network output of a batch (``lcps_model.nn.network.NetOutput``).
        b: the frame; rows: its point rows in the batch.
        thing_classes: thing class ids (the largest one bounds the official thing test).
    """
    vrows = (out.voxel_indices[:, 0] == b).nonzero().squeeze(1)
    first = int(vrows[0]) if vrows.numel() else 0
    voxels = slice(first, first + int(vrows.numel()))  # voxels are sorted by frame first: contiguous
    panoptic = official_frame_panoptic(out.voxel_logits[voxels], out.voxel_indices[voxels],
                                       out.point_voxel[rows] - first, out.center[b, 0], out.offset[b],
                                       None if out.fog is None else out.fog[b], max(int(t) for t in thing_classes),
                                       threshold, kernel, top_k)
    return official_to_toolkit(panoptic, out.voxel_logits.shape[1])
