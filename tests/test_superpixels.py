"""Superpixels: segmentation and relabelling, the network-input encodings, the cache beside
the data (method / parameter mismatch ignored, resumable precompute, the CLI), and the loader
carrying the target frame's label map through resize, flip and zoom."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from jaxdepth.data import augment
from jaxdepth.data import superpixels as sp
from jaxdepth.data import superpixel_cache as spc
from jaxdepth.data.kitti import KITTIRawDataset

from training_fixtures import REPO, make_dataset, subprocess_env

FZ = sp.SuperpixelSettings()
SLIC = sp.SuperpixelSettings(method="slic")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic_sp"))


def _split(root):
    return str(root / "splits" / "train_files.txt")


def _two_regions(h=40, w=60):
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (200, 40, 40)
    img[:, w // 2:] = (30, 160, 220)
    return img


def _same_partition(a, b):
    """Two label maps describe the same partition (ids may differ)."""
    pairs = set(zip(a.ravel().tolist(), b.ravel().tolist()))
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


@pytest.mark.parametrize("settings", [FZ, SLIC], ids=["felzenszwalb", "slic"])
def test_segmentations_are_consecutive_and_follow_colour_edges(settings):
    img = _two_regions()
    labels = sp.compute_superpixels(img, settings)
    assert labels.dtype == np.int32 and labels.shape == img.shape[:2]
    ids = np.unique(labels)
    np.testing.assert_array_equal(ids, np.arange(ids.size))
    # superpixels follow the colour edge: Felzenszwalb exactly, SLIC (pre-smoothed, on a
    # grid) up to a few pixels on the blurred edge column
    side = np.broadcast_to(np.arange(img.shape[1])[None, :] < 30, labels.shape)
    stray = sum(min(side[labels == k].sum(), (~side)[labels == k].sum()) for k in ids)
    if settings.method == "felzenszwalb":
        assert ids.size == 2 and stray == 0
    else:
        assert ids.size > 20 and stray <= img.shape[0]


def test_settings_validate_and_key_only_their_own_parameters():
    with pytest.raises(ValueError, match="method"):
        sp.SuperpixelSettings(method="quickshift")
    with pytest.raises(ValueError, match="min_size"):
        sp.SuperpixelSettings(min_size=0)
    assert sp.SuperpixelSettings(n_segments=5).params() == FZ.params()
    assert sp.SuperpixelSettings(method="slic", scale=3).params() == SLIC.params()
    assert SLIC.params()["sigma"] == 0.8  # not the paper's printed 80


def test_relabel_consecutive_keeps_the_partition():
    rng = np.random.default_rng(0)
    raw = rng.choice([3, 17, 900, 65536 * 3], size=(9, 11))
    out = sp.relabel_consecutive(raw)
    assert out.dtype == np.int32 and set(np.unique(out)) == {0, 1, 2, 3}
    for i, j, k, m in rng.integers(0, 9, size=(50, 4)):
        assert (raw[i, j] == raw[k, m]) == (out[i, j] == out[k, m])


def test_mean_colour_matches_a_loop():
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 4, size=(5, 6))
    image = rng.uniform(size=(5, 6, 3)).astype(np.float32)
    got = sp.mean_colour(image, labels)
    for i, j in np.ndindex(5, 6):
        np.testing.assert_allclose(got[i, j], image[labels == labels[i, j]].mean(axis=0),
                                   rtol=1e-6)


def test_cache_path_sits_beside_the_frames():
    p = sp.cache_path("/d/2011_09_26/drive_sync/image_02/data/0000000005.jpg", "slic")
    assert p == "/d/2011_09_26/drive_sync/superpixels_02/slic/0000000005.npz"
    p = sp.cache_path("/d/sequences/09/image_2/000001.png", "felzenszwalb")
    assert p == "/d/sequences/09/superpixels_2/felzenszwalb/000001.npz"


def test_cache_is_used_only_for_the_same_method_parameters_and_size(tmp_path):
    image_path = str(tmp_path / "image_02" / "data" / "0000000000.png")
    img = _two_regions()
    path = sp.cache_path(image_path, "felzenszwalb")
    planted = np.arange(img.shape[0] * img.shape[1]).reshape(img.shape[:2]) % 7
    sp.save_cached(path, planted, FZ)
    np.testing.assert_array_equal(sp.load_cached(path, FZ, img.shape[:2]), planted)
    # the loader reads a matching entry (the planted labels are not what it would compute)
    np.testing.assert_array_equal(sp.superpixels_for_image(image_path, img, FZ), planted)
    other = sp.SuperpixelSettings(scale=50.0)
    assert sp.load_cached(path, other) is None
    assert sp.load_cached(path, FZ, (img.shape[0] + 1, img.shape[1])) is None
    fresh = sp.superpixels_for_image(image_path, img, other)
    np.testing.assert_array_equal(fresh, sp.compute_superpixels(img, other))
    # SLIC has its own entry; a corrupt file counts as absent
    assert not os.path.exists(sp.cache_path(image_path, "slic"))
    with open(path, "wb") as f:
        f.write(b"not an npz")
    assert sp.load_cached(path, FZ) is None


def test_precompute_is_resumable_and_recomputes_stale_entries(data_root):
    paths = spc.split_image_paths(str(data_root), [_split(data_root)])
    settings = sp.SuperpixelSettings(min_size=20)
    first = spc.precompute(paths, settings, num_workers=2, executor="thread", progress=False)
    assert first == {"total": len(paths), "skipped": 0, "computed": len(paths)}
    again = spc.precompute(paths, settings, num_workers=2, executor="thread", progress=False)
    assert again["computed"] == 0 and again["skipped"] == len(paths)
    os.remove(sp.cache_path(paths[0], "felzenszwalb"))
    assert spc.precompute(paths, settings, 2, "thread", False)["computed"] == 1
    stale = sp.SuperpixelSettings(min_size=21)
    assert spc.precompute(paths[:3], stale, 2, "thread", False)["computed"] == 3
    from jaxdepth.data import io

    img = io.read_rgb(paths[0])
    np.testing.assert_array_equal(sp.load_cached(sp.cache_path(paths[0], "felzenszwalb"),
                                                 stale, img.shape[:2]),
                                  sp.compute_superpixels(img, stale))


def test_precompute_cli(data_root):
    args = [sys.executable, "bin/precompute_superpixels.py", f"--data_path={data_root}",
            "--split=val", "--method=slic", "--num_workers=1", "--progress=false"]
    res = subprocess.run(args, capture_output=True, text=True, cwd=REPO, env=subprocess_env(),
                         timeout=300)
    assert res.returncode == 0, res.stderr
    n = len(open(data_root / "splits" / "val_files.txt").read().split("\n")) - 1
    assert f"{n} images: {n} computed" in res.stdout
    res = subprocess.run(args, capture_output=True, text=True, cwd=REPO, env=subprocess_env(),
                         timeout=300)
    assert f"0 computed, {n} already cached" in res.stdout
    bad = subprocess.run(args[:2] + [f"--data_path={data_root}", "--split=nope"],
                         capture_output=True, text=True, cwd=REPO, env=subprocess_env())
    assert bad.returncode != 0 and "--split=nope" in bad.stderr


def test_loader_carries_resized_flipped_and_zoomed_labels(data_root):
    common = dict(split_file=_split(data_root), height=32, width=64, frame_ids=(0, -1, 1),
                  superpixels=FZ)
    plain = KITTIRawDataset(str(data_root), **common)
    s0 = plain[3]
    from jaxdepth.data import io

    native = sp.compute_superpixels(io.read_rgb(plain.image_path(plain.lines[3], 0)), FZ)
    resized = augment.resize_nearest(native, 64, 32)
    np.testing.assert_array_equal(s0.superpixels, sp.relabel_consecutive(resized))
    assert s0.superpixels.dtype == np.int32
    assert s0.superpixels.max() + 1 == np.unique(s0.superpixels).size

    settings = augment.AugmentSettings(color_jitter=False, flip=True, flip_prob=1.0,
                                       zoom_prob=1.0)
    aug = KITTIRawDataset(str(data_root), is_train=True, augment=settings, **common)
    s1 = aug.load(3, epoch=0)
    assert s1.flipped and s1.zoom is not None
    flipped = np.ascontiguousarray(resized[:, ::-1])
    _, _, (zoomed,) = augment.zoom_crop(np.zeros((1, 32, 64, 3), np.uint8), np.eye(3),
                                        *s1.zoom, labels=[flipped])
    np.testing.assert_array_equal(s1.superpixels, sp.relabel_consecutive(zoomed))
    # the images went through the same flip and zoom
    img = augment.resize_image(io.read_rgb(plain.image_path(plain.lines[3], 0)), 64, 32)
    want_img, _, _ = augment.zoom_crop(img[None, :, ::-1], np.eye(3), *s1.zoom)
    np.testing.assert_allclose(s1.images[0], want_img[0] / 255.0, atol=1e-6)

    from jaxdepth.data.loader import BatchLoader

    batch = next(iter(BatchLoader(plain, 2, shuffle=False, num_threads=0).epoch(0)))
    assert batch.superpixels.shape == (2, 32, 64) and batch.superpixels.dtype == np.int32


def test_data_layer_does_not_import_jax():
    code = ("import sys, jaxdepth.data.superpixels, jaxdepth.data.kitti; "
            "print('jax' in sys.modules, 'skimage.segmentation' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, env=subprocess_env())
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "False"]  # scikit-image is imported when used
