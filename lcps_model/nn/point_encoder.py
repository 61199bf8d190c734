"""Point MLP stream and cylinder (voxel) stream of the LiDAR branch (docs/design.md, Network, official Cylinder3D)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lcps_model.nn.voxelize import POINT_FEATURE_DIM


def scatter_max(src: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """Row-wise maximum of ``src`` over the rows that share an ``index``.

    Initialised with -inf (not zeros) so that the gradient of a maximum goes whole to its winner
    (docs/design.md, Sparse convolution); a segment without rows stays -inf, which callers with empty segments must handle.

    Args:
        src: (N, C) float features.
        index: (N,) int64 segment of each row, in ``[0, num_segments)``.
        num_segments: S, the number of output rows.

    Returns:
        (S, C) maxima, same dtype and device as ``src``.
    """
    out = src.new_full((num_segments, src.shape[1]), float("-inf"))
    return out.scatter_reduce(0, index[:, None].expand(-1, src.shape[1]), src, "amax", include_self=False)


class PointMLP(nn.Module):
    """Official Cylinder3D ``PPmodel``: BN, then Linear-BN-ReLU layers, then a plain Linear.

    With ``widths = (64, 128, 256, 256)``: BN(9), 9->64, BN, ReLU, 64->128, BN, ReLU, 128->256,
    BN, ReLU, 256->256.
    """

    def __init__(self, widths: tuple[int, ...], in_dim: int = POINT_FEATURE_DIM, per_scan: bool = True):
        super().__init__()
        self.per_scan = per_scan
        layers: list[nn.Module] = [nn.BatchNorm1d(in_dim)]
        prev = in_dim
        for w in widths[:-1]:
            layers += [nn.Linear(prev, w), nn.BatchNorm1d(w), nn.ReLU()]
            prev = w
        layers.append(nn.Linear(prev, widths[-1]))
        self.net = nn.Sequential(*layers)
        self.out_dim = widths[-1]

    def forward(self, point_features: Tensor, scan_sizes: list[int] | None = None) -> Tensor:
        """(N, 9) float32 input features -> (N, widths[-1]) float32 point features.

        Args:
            point_features: (N, 9) float32, the rows of each scan contiguous.
            scan_sizes: points per scan, in row order (sum N). With ``per_scan`` in training the MLP
                runs once per scan (official ``PPmodel`` per scan: BatchNorm statistics of that scan
                alone); None or eval mode: one pass over all rows.
        """
        if not (self.per_scan and self.training and scan_sizes is not None and len(scan_sizes) > 1):
            return self.net(point_features)
        parts = torch.split(point_features, scan_sizes)
        # An empty scan has nothing to normalise; its (0, C) slot keeps the row order.
        outs = [self.net(part) if part.shape[0] else part.new_zeros((0, self.out_dim)) for part in parts]
        return torch.cat(outs, dim=0)


@dataclass(frozen=True)
class EncodedPoints:
    """Output of :class:`CylinderEncoder`.

    Attributes:
        point_features: (N, point_mlp[-1]) float32 per-point MLP features (fusion reads these).
        voxel_features: (V, voxel_feature_dim) float32 cylinder-stream features, rows as
            ``CylinderVoxels.voxel_keys``.
    """

    point_features: Tensor
    voxel_features: Tensor


class CylinderEncoder(nn.Module):
    """Point MLP, per-voxel max of the point features, then Linear to the cylinder-stream width."""

    def __init__(self, point_mlp: tuple[int, ...], voxel_feature_dim: int, per_scan_bn: bool = True):
        super().__init__()
        self.point_mlp = PointMLP(point_mlp, per_scan=per_scan_bn)
        self.voxel_proj = nn.Linear(point_mlp[-1], voxel_feature_dim)

    def forward(self, point_features: Tensor, point_voxel: Tensor, num_voxels: int,
                scan_sizes: list[int] | None = None) -> EncodedPoints:
        """Encode points and pool them into their voxels.

        Args:
            point_features: (N, 9) float32 from ``cylindrical_voxelize``.
            point_voxel: (N,) int64 voxel row of each point; every row in ``[0, V)`` has a point.
            num_voxels: V.
            scan_sizes: points per scan (``PointMLP.forward``), or None.

        Returns:
            ``EncodedPoints`` with (N, 256) point and (V, 128) voxel features at paper sizes.
        """
        feats = self.point_mlp(point_features, scan_sizes)
        pooled = scatter_max(feats, point_voxel, num_voxels)  # (V, 256)
        return EncodedPoints(point_features=feats, voxel_features=self.voxel_proj(pooled))
