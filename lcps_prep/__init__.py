"""Offline prep stage: dataset readers, geometry, ACPA alignment, shard writing. Never imports torch."""

__version__ = "0.1.0"
