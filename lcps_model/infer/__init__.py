"""Inference: the predictor, panoptic post-processing, evaluation over shards, benchmark export
and pictures of predictions (docs/design.md, Post-processing and Evaluation)."""
