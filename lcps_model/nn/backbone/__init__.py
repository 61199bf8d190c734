"""Sparse 3D backbones over cylindrical voxels (Cylinder3D)."""

from lcps_model.nn.backbone.cylinder3d import Cylinder3D, TrunkFeatures

__all__ = ["Cylinder3D", "TrunkFeatures"]
