"""BatchLoader: determinism, epoch order, sharding, drop_last, prefetch and error propagation."""
import subprocess
import sys
import threading

import numpy as np
import pytest

import kitti_fixtures as kf
from jaxdepth.data.augment import AugmentSettings, sample_rng
from jaxdepth.data.batch import Batch
from jaxdepth.data.errors import ImageError
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.loader import BatchLoader
from jaxdepth.data.sample import Sample


class CountingDataset:
    """Samples whose pixels encode the index and an (epoch, index)-seeded random value."""

    def __init__(self, n, fail_at=None):
        self.n, self.fail_at = n, fail_at
        self.threads = set()

    def __len__(self):
        return self.n

    def load(self, index, epoch=0):
        self.threads.add(threading.get_ident())
        if index == self.fail_at:
            raise ImageError("broken on purpose", f"frame{index}.png")
        noise = sample_rng(0, epoch, index).random()
        img = np.full((2, 4, 4, 3), index, np.float32)
        return Sample(images=img, images_aug=img + noise, K=np.eye(3, dtype=np.float32),
                      pyramid=(img[0, :2, :2],), speed=np.float32(index), index=index)


def _ids(batch: Batch):
    return batch.speed.astype(int).tolist()


def test_same_seed_same_batches_and_epochs_differ():
    ds = CountingDataset(20)
    a = [_ids(b) for b in BatchLoader(ds, 4, seed=1).epoch(0)]
    b = [_ids(b) for b in BatchLoader(ds, 4, seed=1, num_threads=0).epoch(0)]
    assert a == b
    c = [_ids(b) for b in BatchLoader(ds, 4, seed=1).epoch(1)]
    assert a != c
    assert sorted(sum(a, [])) == sorted(sum(c, [])) == list(range(20))
    d = [_ids(b) for b in BatchLoader(ds, 4, seed=2).epoch(0)]
    assert a != d
    # augmentation randomness follows (epoch, index), not the thread that ran it
    b0 = next(iter(BatchLoader(ds, 4, seed=1).epoch(0)))
    b1 = next(iter(BatchLoader(ds, 4, seed=1, num_threads=3).epoch(0)))
    np.testing.assert_array_equal(b0.images_aug, b1.images_aug)


def test_iter_uses_set_epoch_and_no_shuffle():
    ds = CountingDataset(6)
    loader = BatchLoader(ds, 3, seed=0, shuffle=False)
    assert [_ids(b) for b in loader] == [[0, 1, 2], [3, 4, 5]]
    loader = BatchLoader(ds, 3, seed=0)
    loader.set_epoch(5)
    assert [_ids(b) for b in loader] == [_ids(b) for b in loader.epoch(5)]


def test_drop_last():
    ds = CountingDataset(10)
    loader = BatchLoader(ds, 4, seed=0)
    assert len(loader) == 2 and [len(_ids(b)) for b in loader] == [4, 4]
    loader = BatchLoader(ds, 4, seed=0, drop_last=False)
    assert len(loader) == 3 and [len(_ids(b)) for b in loader] == [4, 4, 2]
    assert sorted(sum((_ids(b) for b in loader), [])) == list(range(10))


@pytest.mark.parametrize("processes", [2, 3])
def test_shards_concatenate_to_global_batch(processes):
    ds = CountingDataset(25)
    glob = [_ids(b) for b in BatchLoader(ds, 6, seed=4).epoch(2)]
    shards = [[_ids(b) for b in BatchLoader(ds, 6, seed=4, process_index=p,
                                             process_count=processes).epoch(2)]
              for p in range(processes)]
    for k, g in enumerate(glob):
        parts = [shards[p][k] for p in range(processes)]
        assert all(len(p) == 6 // processes for p in parts)
        assert sum(parts, []) == g


def test_bad_arguments():
    ds = CountingDataset(8)
    with pytest.raises(ValueError, match="divisible"):
        BatchLoader(ds, 5, process_count=2)
    with pytest.raises(ValueError, match="drop_last"):
        BatchLoader(ds, 4, process_count=2, drop_last=False)
    with pytest.raises(ValueError, match="process_index"):
        BatchLoader(ds, 4, process_index=2, process_count=2)


def test_worker_error_propagates_and_threads_used():
    ds = CountingDataset(12, fail_at=7)
    loader = BatchLoader(ds, 4, seed=0, shuffle=False, num_threads=2, prefetch=2)
    it = iter(loader)
    assert _ids(next(it)) == [0, 1, 2, 3]
    with pytest.raises(ImageError, match="frame7.png"):
        next(it)
    loader.close()
    ok = CountingDataset(40)
    with BatchLoader(ok, 4, seed=0, num_threads=2) as loader:
        for i, _ in enumerate(loader):
            if i == 2:
                break               # abandoning an epoch mid-way must not hang
    assert len(ok.threads) >= 1


def test_kitti_batches_reproducible(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=6, width=48, height=24)
    lines = [f"{kf.DRIVE} {i} l" for i in range(1, 5)]
    mk = lambda: KITTIRawDataset(root, split_lines=lines, height=12, width=24,  # noqa: E731
                                 is_train=True, augment=AugmentSettings(zoom_prob=0.5),
                                 load_oxts=True, load_poses=True, seed=7)
    a = list(BatchLoader(mk(), 2, seed=7).epoch(0))
    b = list(BatchLoader(mk(), 2, seed=7, num_threads=0).epoch(0))
    assert len(a) == 2
    for x, y in zip(a, b):
        for name in ("images", "images_aug", "K", "poses_gt", "speed", "timestamps", "gps"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
        assert x.images.shape == (2, 3, 12, 24, 3) and x.poses_gt.shape == (2, 3, 4, 4)
        assert [p.shape for p in x.pyramid] == [(2, 6, 12, 3), (2, 3, 6, 3), (2, 1, 3, 3)]
        assert x.depth_gt is None and x.material is None


def test_data_layer_does_not_import_jax():
    code = ("import sys; import jaxdepth.data.kitti, jaxdepth.data.loader, "
            "jaxdepth.data.augment, jaxdepth.data.gt_export; assert 'jax' not in sys.modules")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
