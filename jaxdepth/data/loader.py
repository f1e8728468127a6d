"""Batching with a deterministic per-epoch order, thread-pool prefetch and per-process shards.

The order of epoch e is a permutation drawn from (seed, e); sample i of epoch e is augmented
with the generator of (dataset seed, e, i). Both are independent of thread scheduling, so the
same seed gives the same batches. `batch_size` is the *global* batch: process p of P takes
the p-th contiguous slice of every global batch, so the shards of all processes concatenate
to the global batch. Decoding and resizing run in OpenCV, which releases the GIL, so a
thread pool is enough (no worker processes, nothing to pickle).
"""
from __future__ import annotations

import collections
import concurrent.futures
import logging
from typing import Iterator, List

import numpy as np

from jaxdepth.data.batch import Batch
from jaxdepth.data.sample import collate

log = logging.getLogger(__name__)


class BatchLoader:
    """Iterable of `Batch` (numpy arrays) over a dataset with `__len__` and `load(i, epoch)`
    (or `__getitem__`).

    `loader.epoch(e)` iterates epoch e; `iter(loader)` iterates the epoch set by
    `set_epoch` (default 0). `len(loader)` is the number of batches per epoch.
    """

    def __init__(self, dataset, batch_size: int, seed: int = 0, shuffle: bool = True,
                 drop_last: bool = True, num_threads: int = 2, prefetch: int = 2,
                 process_index: int = 0, process_count: int = 1):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not 0 <= process_index < process_count:
            raise ValueError(f"process_index {process_index} not in [0, {process_count})")
        if batch_size % process_count:
            raise ValueError(f"global batch_size {batch_size} is not divisible by "
                             f"process_count {process_count}")
        if process_count > 1 and not drop_last:
            raise ValueError("multi-process loading needs drop_last=True (a partial last "
                             "batch would give the processes different step counts)")
        if num_threads < 0 or prefetch < 1:
            raise ValueError(f"need num_threads >= 0 and prefetch >= 1, got {num_threads}, "
                             f"{prefetch}")
        self.dataset = dataset
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.shuffle, self.drop_last = bool(shuffle), bool(drop_last)
        self.num_threads, self.prefetch = int(num_threads), int(prefetch)
        self.process_index, self.process_count = int(process_index), int(process_count)
        self.local_batch_size = self.batch_size // self.process_count
        self._epoch = 0
        self._executor = None
        load = getattr(dataset, "load", None)
        self._load = load if load is not None else (lambda i, epoch: dataset[i])

    # -- order
    def __len__(self) -> int:
        n = len(self.dataset)
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def set_epoch(self, epoch: int) -> None:
        self._epoch = int(epoch)

    def order(self, epoch: int) -> np.ndarray:
        """(N,) dataset indices of epoch `epoch` (a permutation from (seed, epoch))."""
        n = len(self.dataset)
        if not self.shuffle:
            return np.arange(n)
        return np.random.default_rng((self.seed, int(epoch))).permutation(n)

    def batch_indices(self, epoch: int) -> List[np.ndarray]:
        """This process's dataset indices for every batch of the epoch."""
        order = self.order(epoch)
        out = []
        for b in range(len(self)):
            glob = order[b * self.batch_size:(b + 1) * self.batch_size]
            out.append(np.array_split(glob, self.process_count)[self.process_index])
        return out

    # -- iteration
    def _pool(self):
        if self._executor is None and self.num_threads > 0:
            self._executor = concurrent.futures.ThreadPoolExecutor(
                self.num_threads, thread_name_prefix="jaxdepth-loader")
        return self._executor

    def epoch(self, epoch: int, start: int = 0) -> Iterator[Batch]:
        """Batches of epoch `epoch` from batch number `start` on (a resumed run skips the
        batches it has trained on without decoding them); up to `prefetch` batches are
        decoded ahead."""
        batches = iter(self.batch_indices(epoch)[start:])
        pool = self._pool()
        if pool is None:
            for idx in batches:
                yield collate([self._load(int(i), epoch) for i in idx])
            self._report(epoch)
            return
        pending = collections.deque()

        def submit():
            idx = next(batches, None)
            if idx is not None:
                pending.append([pool.submit(self._load, int(i), epoch) for i in idx])

        for _ in range(self.prefetch):
            submit()
        try:
            while pending:
                samples = [f.result() for f in pending.popleft()]
                submit()
                yield collate(samples)
        finally:
            for futures in pending:
                for f in futures:
                    f.cancel()
        self._report(epoch)

    def __iter__(self) -> Iterator[Batch]:
        return self.epoch(self._epoch)

    def _report(self, epoch):
        bad = getattr(self.dataset, "num_bad_samples", 0)
        if bad:
            log.warning("epoch %d: %d bad sample(s) skipped so far", epoch, bad)

    @property
    def num_bad_samples(self) -> int:
        return getattr(self.dataset, "num_bad_samples", 0)

    def close(self) -> None:
        """Stops the worker threads (pending work is cancelled)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
