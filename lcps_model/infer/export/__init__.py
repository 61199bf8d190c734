"""Benchmark submission files (docs/design.md, Benchmark outputs): nuScenes lidarseg / panoptic, SemanticKITTI .label."""

from lcps_model.infer.export.nuscenes import NuScenesSubmission, lidarseg_values, panoptic_values, read_lidarseg_submission, submission_meta
from lcps_model.infer.export.semantickitti import (
    KittiSubmission, kitti_eval_labels, kitti_label_values, read_kitti_label_file, split_token,
)

__all__ = [
    "KittiSubmission", "NuScenesSubmission", "kitti_eval_labels", "kitti_label_values",
    "lidarseg_values", "panoptic_values", "read_kitti_label_file", "read_lidarseg_submission", "split_token",
    "submission_meta",
]
