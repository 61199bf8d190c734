"""LCPS network assembly; this class is the LiDAR-only baseline ("LCPS (Baseline)", SPEC §5, §10).

Stages of ``forward`` (each a method, so fusion variants subclass and replace one):

1. ``voxelize``: points -> cylindrical cells and 9 input features.
2. ``encode``: point MLP (N, 256) and cylinder stream (V, 128).
3. ``fuse``: the fusion hook, (V, 128) voxel features in and out; the identity here.
4. ``compress`` + ``backbone``: Linear 128 -> 16 + ReLU, Cylinder3D U-Net -> (V, 128).
5. ``predict``: semantic logits per voxel (and per point), BEV center / offset (/ FOG).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from torch import Tensor, nn

from lcps_model.backbone import Cylinder3D
from lcps_model.batch import PointBatch
from lcps_model.config import ModelConfig
from lcps_model.heads import BevHead, SemanticHead, bev_max_pool
from lcps_model.point_encoder import CylinderEncoder, EncodedPoints
from lcps_model.sparse import SparseConvTensor
from lcps_model.voxelize import CylinderVoxels, cylindrical_voxelize


@dataclass(frozen=True)
class NetOutput:
    """Raw network outputs of one batch (R, P = grid rho / phi cells, M = classes).

    Attributes:
        voxel_logits: (V, M) float32 semantic logits per occupied voxel.
        voxel_indices: (V, 4) int32 [b, r, p, z] of each voxel, rows as ``voxel_logits``.
        point_voxel: (N,) int64 voxel row of each input point.
        point_grid_index: (N, 3) int64 [r, p, z] cell of each input point.
        point_logits: (N, M) float32 logits of each point's voxel (``voxel_logits[point_voxel]``).
        center: (B, 1, R, P) float32 center heatmap in (0, 1).
        offset: (B, 2, R, P) float32 offset to the instance centre, in cells, channels (rho, phi).
        fog: (B, 1, R, P) float32 foreground logits (before sigmoid), or None without FOG.
    """

    voxel_logits: Tensor
    voxel_indices: Tensor
    point_voxel: Tensor
    point_grid_index: Tensor
    point_logits: Tensor
    center: Tensor
    offset: Tensor
    fog: Optional[Tensor]


class LCPSNet(nn.Module):
    """LiDAR-only LCPS: cylinder encoder, Cylinder3D backbone, semantic + BEV heads."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = CylinderEncoder(cfg.point_mlp, cfg.voxel_feature_dim)
        self.compress = nn.Sequential(nn.Linear(cfg.voxel_feature_dim, cfg.backbone_in_dim), nn.ReLU())
        self.backbone = Cylinder3D(cfg.backbone_in_dim, cfg.backbone_channels, cfg.grid.shape)
        out_dim = self.backbone.out_channels
        self.semantic_head = SemanticHead(out_dim, cfg.num_classes)
        self.center_head = BevHead(out_dim, cfg.bev_head_channels, 1, sigmoid=True)
        self.offset_head = BevHead(out_dim, cfg.bev_head_channels, 2)
        self.fog_head = BevHead(out_dim, cfg.bev_head_channels, 1) if cfg.use_fog else None

    def voxelize(self, batch: PointBatch) -> CylinderVoxels:
        """Stage 1: cylindrical cells and input features of ``batch`` (no parameters)."""
        return cylindrical_voxelize(batch.xyz, batch.intensity, batch.batch_index, self.cfg.grid)

    def encode(self, voxels: CylinderVoxels) -> EncodedPoints:
        """Stage 2: (N, 256) point features and (V, 128) cylinder-stream voxel features."""
        return self.encoder(voxels.point_features, voxels.point_voxel, voxels.num_voxels)

    def fuse(self, voxel_features: Tensor, point_features: Tensor, batch: PointBatch,
             voxels: CylinderVoxels) -> Tensor:
        """Stage 3, the fusion hook: identity in the LiDAR-only baseline.

        Args:
            voxel_features: (V, voxel_feature_dim) float32 cylinder stream (theta_p).
            point_features: (N, point_mlp[-1]) float32 point MLP features.
            batch: the input (fusion subclasses read their image / pair fields from it).
            voxels: the voxelisation (point -> voxel rows, voxel sites).

        Returns:
            (V, voxel_feature_dim) float32 voxel features for the backbone.
        """
        return voxel_features

    def predict(self, features: SparseConvTensor, voxels: CylinderVoxels, batch_size: int) -> NetOutput:
        """Stage 5: heads on the backbone output (V, C) at the voxel sites."""
        voxel_logits = self.semantic_head(features)
        bev = bev_max_pool(features.features, voxels.voxel_indices, batch_size, self.cfg.grid.shape)
        return NetOutput(
            voxel_logits=voxel_logits,
            voxel_indices=voxels.voxel_indices,
            point_voxel=voxels.point_voxel,
            point_grid_index=voxels.grid_index,
            point_logits=voxel_logits[voxels.point_voxel],
            center=self.center_head(bev),
            offset=self.offset_head(bev),
            fog=self.fog_head(bev) if self.fog_head is not None else None,
        )

    def forward(self, batch: PointBatch) -> NetOutput:
        """Run all stages on a batch.

        Raises:
            ValueError: when the batch has no points.
        """
        if batch.num_points == 0:
            raise ValueError("PointBatch has no points; the network needs at least one point per batch")
        voxels = self.voxelize(batch)
        encoded = self.encode(voxels)
        voxel_features = self.fuse(encoded.voxel_features, encoded.point_features, batch, voxels)
        features = self.backbone(self.compress(voxel_features), voxels.voxel_indices, batch.batch_size)
        return self.predict(features, voxels, batch.batch_size)
