"""The quadtree trainer's data sampling across ranks; the process-group plumbing both trainers share
(torchrun environment, DDP wrapping, reductions) is `pipeline.base.distributed`, re-exported here.

Every rank sees its own slice of the data (`ResumableSampler`).
"""

from __future__ import annotations

from typing import Iterator

from torch.utils.data import DistributedSampler

from pipeline.base.distributed import (DistContext, all_reduce_sum, cleanup_distributed, gather_floats,
                                  setup_distributed, wrap_model)

__all__ = ["DistContext", "setup_distributed", "cleanup_distributed", "wrap_model", "ResumableSampler",
           "all_reduce_sum", "gather_floats"]


class ResumableSampler(DistributedSampler):
    """DistributedSampler that yields (index, epoch) keys and can start part-way into an epoch.

    The epoch travels with the index so that the dataset's augmentation draws depend only on
    (seed, epoch, index): a resumed run sees exactly the samples and flips of an uninterrupted one.
    `set_start(n)` skips this rank's first n samples of the current epoch (used once, on resume).
    """

    def __init__(self, dataset, ctx: DistContext, shuffle: bool, seed: int, drop_last: bool = False) -> None:
        super().__init__(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=shuffle, seed=seed,
                         drop_last=drop_last)
        self._start = 0

    def set_start(self, n: int) -> None:
        self._start = int(n)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        indices = list(super().__iter__())[self._start:]
        self._start = 0
        return iter([(i, self.epoch) for i in indices])

    def __len__(self) -> int:
        return self.num_samples - self._start
