"""Network parts: the model config and presets, voxels, LiDAR and image streams, fusion, sparse
convolution, backbone, heads, and the assembled LCPSNet (docs/design.md, Network)."""
