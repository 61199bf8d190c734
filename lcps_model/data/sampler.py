"""Epoch-seeded frame order and per-frame augmentation seeds, split across DDP ranks.

All randomness of data loading comes from here: for epoch e the frame order and the augmentation
seed of every position are functions of (seed, epoch) only, so a run resumed at (epoch, step)
sees exactly the frames and augmentations it would have seen, with any number of loader workers.
"""

from __future__ import annotations

from typing import Iterator

import torch
from torch.utils.data import DistributedSampler

_MASK = (1 << 63) - 1


class FrameSampler(DistributedSampler):
    """DistributedSampler that yields ``(frame_index, augmentation_seed)`` pairs.

    Args:
        num_frames: frames in the dataset.
        num_replicas, rank: DDP world size and this process's rank (1 and 0 without DDP).
        shuffle: permute frames every epoch.
        seed: the run's seed.
        drop_last: drop the tail so every rank gets the same count (else the tail is padded by
            repeating frames, as DistributedSampler does).

    Call ``set_epoch(e)`` before each epoch and ``skip(n)`` to start an epoch at its n-th sample
    (resume).
    """

    def __init__(self, num_frames: int, num_replicas: int = 1, rank: int = 0, shuffle: bool = True,
                 seed: int = 0, drop_last: bool = False) -> None:
        super().__init__(range(num_frames), num_replicas=num_replicas, rank=rank, shuffle=shuffle,
                         seed=seed, drop_last=drop_last)
        self._skip = 0

    def skip(self, n: int) -> None:
        """Skip the first ``n`` samples of the current epoch (reset by ``set_epoch``)."""
        self._skip = int(n)

    def set_epoch(self, epoch: int) -> None:
        super().set_epoch(epoch)
        self._skip = 0

    def __len__(self) -> int:
        return self.num_samples - self._skip

    def __iter__(self) -> Iterator[tuple[int, int]]:
        indices = list(super().__iter__())
        # Seeds are drawn for every position of the epoch and split across ranks the way
        # DistributedSampler splits indices, so no two ranks share a seed.
        g = torch.Generator().manual_seed((self.seed * 1_000_003 + self.epoch * 7_919 + 1) & _MASK)
        seeds = torch.randint(0, 1 << 62, (self.total_size,), generator=g, dtype=torch.int64)
        seeds = seeds[self.rank:self.total_size:self.num_replicas].tolist()
        pairs = list(zip(indices, seeds))
        return iter(pairs[self._skip:])
