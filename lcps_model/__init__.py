"""Torch side of the LCPS toolkit: model, training targets, losses, post-processing."""
