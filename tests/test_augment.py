"""Augmentation: HSV against skimage / colorsys, jitter shared by the frames of a sample, flip
and zoom intrinsics against blob positions in the transformed images, resizing geometry."""
import colorsys

import cv2
import numpy as np
import pytest
import skimage.color

from jaxdepth.data import augment
from jaxdepth.data.calib import scale_intrinsics
from jaxdepth.data.sample import prepare_sample


def _colours(n=500, seed=0):
    rng = np.random.default_rng(seed)
    c = rng.random((n, 3)).astype(np.float32)
    edge = np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                     [1, 1, 0], [0, 1, 1], [1, 0, 1], [0.2, 0.2, 0.7], [0.7, 0.7, 0.2]],
                    np.float32)
    return np.concatenate([c, edge])


def test_rgb_to_hsv_matches_skimage():
    c = _colours()
    np.testing.assert_allclose(augment.rgb_to_hsv(c), skimage.color.rgb2hsv(c[None])[0],
                               atol=2e-6)


def test_hsv_round_trip():
    c = _colours(seed=1)
    np.testing.assert_allclose(augment.hsv_to_rgb(augment.rgb_to_hsv(c)), c, atol=2e-6)


@pytest.mark.parametrize("shift", [-0.1, -0.03, 0.0, 0.07, 0.1, 0.5])
def test_adjust_hue_matches_colorsys(shift):
    c = _colours(200, seed=2)
    ref = np.array([colorsys.hsv_to_rgb((h + shift) % 1.0, s, v)
                    for h, s, v in (colorsys.rgb_to_hsv(*p) for p in c.astype(np.float64))])
    np.testing.assert_allclose(augment.adjust_hue(c[None], shift)[0], ref, atol=3e-6)


def test_adjust_hue_equals_hsv_round_trip():
    img = np.random.default_rng(7).random((2, 5, 6, 3)).astype(np.float32)
    img[0, 0, :3] = [[0.3, 0.3, 0.3], [1, 0, 0], [0.2, 0.9, 0.9]]   # grey and ties
    for shift in (-0.1, 0.04, 0.25):
        hsv = augment.rgb_to_hsv(img)
        hsv[..., 0] = np.mod(hsv[..., 0] + shift, 1.0)
        np.testing.assert_allclose(augment.adjust_hue(img, shift), augment.hsv_to_rgb(hsv),
                                   atol=3e-6)


def test_brightness_contrast_saturation_properties():
    rng = np.random.default_rng(3)
    img = rng.uniform(0.2, 0.7, (2, 6, 7, 3)).astype(np.float32)
    grey = img @ np.array([0.2989, 0.587, 0.114], np.float32)
    # brightness scales intensities; 1 is the identity
    np.testing.assert_allclose(augment.adjust_brightness(img, 1.2), np.minimum(1.2 * img, 1),
                               rtol=1e-6)
    # contrast keeps each image's mean grey; factor 0 gives that constant
    out = augment.adjust_contrast(img, 0.9)
    # (torchvision's grey weights sum to 0.9999, hence the 1e-5 tolerance)
    np.testing.assert_allclose((out @ np.array([0.2989, 0.587, 0.114])).mean(axis=(1, 2)),
                               grey.mean(axis=(1, 2)), atol=1e-5)
    flat = augment.adjust_contrast(img, 0.0)
    np.testing.assert_allclose(flat, np.broadcast_to(grey.mean(axis=(1, 2))[:, None, None, None],
                                                     img.shape), atol=1e-6)
    # saturation 0 is the per-pixel grey in all channels
    np.testing.assert_allclose(augment.adjust_saturation(img, 0.0),
                               np.repeat(grey[..., None], 3, -1), atol=1e-6)
    ident = augment.ColorJitterParams((3, 1, 0, 2), 1.0, 1.0, 1.0, 0.0)
    np.testing.assert_allclose(augment.apply_color_jitter(img, ident), img, atol=2e-6)


def test_jitter_order_is_random_permutation():
    settings = augment.AugmentSettings()
    orders = set()
    for i in range(300):
        p = augment.sample_color_jitter(augment.sample_rng(0, 0, i), settings)
        assert sorted(p.order) == [0, 1, 2, 3]
        assert 0.8 <= p.brightness <= 1.2 and 0.8 <= p.contrast <= 1.2
        assert 0.8 <= p.saturation <= 1.2 and -0.1 <= p.hue <= 0.1
        orders.add(p.order)
    assert len(orders) == 24
    # the order matters: brightness then hue differs from hue after saturation etc.
    img = np.random.default_rng(0).random((1, 4, 4, 3)).astype(np.float32)
    a = augment.apply_color_jitter(img, augment.ColorJitterParams((0, 1, 2, 3), 1.2, 0.8, 1.2, .1))
    b = augment.apply_color_jitter(img, augment.ColorJitterParams((3, 2, 1, 0), 1.2, 0.8, 1.2, .1))
    assert np.abs(a - b).max() > 1e-3


def _always_jitter():
    return augment.AugmentSettings(color_jitter_prob=1.0, flip=False)


def test_jitter_shared_by_frames_and_images_stay_clean():
    rng0 = np.random.default_rng(5)
    frame = rng0.integers(0, 256, (20, 30, 3)).astype(np.uint8)
    other = rng0.integers(0, 256, (20, 30, 3)).astype(np.uint8)
    K = np.array([[20.0, 0, 14.5], [0, 20, 9.5], [0, 0, 1]])
    s = prepare_sample([frame, frame, other], K, 30, 20, rng=augment.sample_rng(0, 0, 1),
                       settings=_always_jitter())
    assert s.color_params is not None
    # identical frames receive the identical transform
    np.testing.assert_array_equal(s.images_aug[0], s.images_aug[1])
    # clean images are the plain conversion of the decoded frames
    np.testing.assert_array_equal(s.images[0], frame.astype(np.float32) / 255)
    np.testing.assert_array_equal(s.images[2], other.astype(np.float32) / 255)
    assert np.abs(s.images_aug - s.images).mean() > 1e-3
    # each jittered frame equals the per-frame transform with the recorded parameters
    for f in range(3):
        np.testing.assert_allclose(
            s.images_aug[f], augment.apply_color_jitter(s.images[f], s.color_params), atol=1e-6)
    # a different frame got the same parameters (not a fresh draw): redo with one frame only
    single = prepare_sample([other], K, 30, 20, rng=augment.sample_rng(0, 0, 1),
                            settings=_always_jitter())
    assert single.color_params == s.color_params
    np.testing.assert_allclose(single.images_aug[0], s.images_aug[2], atol=1e-6)


def test_no_jitter_when_gate_closed():
    frame = np.full((8, 8, 3), 100, np.uint8)
    s = prepare_sample([frame], np.eye(3), 8, 8, rng=augment.sample_rng(0, 0, 0),
                       settings=augment.AugmentSettings(color_jitter_prob=0.0, flip=False))
    assert s.color_params is None
    np.testing.assert_array_equal(s.images_aug, s.images)


def _blob(width, height, x, y, sigma=1.6):
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    g = np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma ** 2))
    return np.repeat(g[..., None], 3, -1).astype(np.float32)


def _centroid(img):
    w = img[..., 0].astype(np.float64)
    w = np.where(w > 0.05 * w.max(), w, 0)
    ys, xs = np.mgrid[:img.shape[0], :img.shape[1]]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


def _project(K, X):
    p = K @ X
    return p[:2] / p[2]


def test_flip_intrinsics_mirror_point():
    K = np.array([[50.0, 0.0, 21.3], [0.0, 48.0, 11.2], [0.0, 0.0, 1.0]])
    W, H = 48, 24
    X = np.array([0.7, -0.2, 3.0])
    x, y = _project(K, X)
    Kf = augment.flip_intrinsics(K, W)
    xf, yf = _project(Kf, X * np.array([-1, 1, 1]))
    assert xf == pytest.approx(W - 1 - x) and yf == pytest.approx(y)
    # the blob drawn at the projection lands on the flipped-K projection after flipping
    img = _blob(W, H, x, y)
    c, cf = _centroid(img), _centroid(augment.flip_horizontal(img))
    np.testing.assert_allclose(cf, [W - 1 - c[0], c[1]], atol=1e-9)
    np.testing.assert_allclose(cf, [xf, yf], atol=0.02)
    # centred principal point: K unchanged (Monodepth2's assumption)
    Kc = K.copy()
    Kc[0, 2] = (W - 1) / 2
    np.testing.assert_allclose(augment.flip_intrinsics(Kc, W), Kc)


def test_flip_poses_consistent():
    """Project a target point into a source view; in the mirrored world (flipped K, mirrored
    points, M T M) it lands on the mirrored pixel."""
    W = 64
    K = np.array([[40.0, 0.0, 30.2], [0.0, 40.0, 15.1], [0.0, 0.0, 1.0]])
    rot = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]))[0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, [0.3, -0.05, -0.9]
    X = np.array([1.2, 0.4, 6.0, 1.0])
    x, y = _project(K, (T @ X)[:3])
    M = np.diag([-1.0, 1, 1, 1])
    xf, yf = _project(augment.flip_intrinsics(K, W), (augment.mirror_poses(T) @ (M @ X))[:3])
    assert xf == pytest.approx(W - 1 - x) and yf == pytest.approx(y)


@pytest.mark.parametrize("fx_frac,fy_frac", [(0.6, 0.8), (0.53, 0.97), (1.0, 0.5)])
def test_zoom_crop_updates_K(fx_frac, fy_frac):
    W, H = 96, 48
    K = np.array([[60.0, 0.0, 47.2], [0.0, 58.0, 23.6], [0.0, 0.0, 1.0]])
    X = np.array([0.25, 0.1, 2.0])            # projects inside the central crop
    x, y = _project(K, X)
    img = _blob(W, H, x, y, sigma=2.0)
    out, K2, _ = augment.zoom_crop(img[None], K, fx_frac, fy_frac)
    np.testing.assert_allclose(_centroid(out[0]), _project(K2, X), atol=0.05)
    cw, ch = round(fx_frac * W), round(fy_frac * H)
    assert K2[0, 0] == pytest.approx(K[0, 0] * W / cw)
    assert K2[1, 1] == pytest.approx(K[1, 1] * H / ch)


def test_zoom_probability_and_shared_crop():
    rng0 = np.random.default_rng(0)
    frame = rng0.random((24, 40, 3)).astype(np.float32)
    images = np.stack([frame, frame])
    K = np.array([[30.0, 0, 19.5], [0, 30, 11.5], [0, 0, 1]])
    label = np.arange(24 * 40).reshape(24, 40)
    out, K2, labs, fr = augment.zoom(images, K, np.random.default_rng(1), p=1.0, labels=[label])
    assert fr is not None and 0.5 <= fr[0] <= 1 and 0.5 <= fr[1] <= 1
    np.testing.assert_array_equal(out[0], out[1])
    assert labs[0].shape == label.shape and set(np.unique(labs[0])) <= set(label.ravel())
    same, K3, _, none = augment.zoom(images, K, np.random.default_rng(1), p=0.0)
    assert none is None and same is images and np.array_equal(K3, K)


def test_resize_intrinsics_follow_blob():
    """K scaling (pixel centres at integers) agrees with where cv2.INTER_AREA moves content."""
    W0, H0, W, H = 1242, 375, 640, 192
    K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
    K2 = scale_intrinsics(K, (W0, H0), (W, H))
    for X in ([0.0, 0.0, 10.0], [-5.0, 1.0, 12.0], [6.0, -1.2, 9.0]):
        X = np.array(X)
        x, y = _project(K, X)
        small = augment.resize_image(_blob(W0, H0, x, y, sigma=4.0), W, H)
        np.testing.assert_allclose(_centroid(small), _project(K2, X), atol=0.03)


def test_resize_nearest_pixel_centred():
    lab = np.array([[1, 2], [3, 4]])
    np.testing.assert_array_equal(augment.resize_nearest(lab, 4, 4),
                                  np.kron(lab, np.ones((2, 2), int)))
    big = np.arange(36).reshape(6, 6)
    np.testing.assert_array_equal(augment.resize_nearest(big, 3, 3), big[1::2, 1::2])


def test_pyramid_is_cascaded():
    img = np.random.default_rng(0).random((32, 64, 3)).astype(np.float32)
    pyr = augment.build_pyramid(img)
    assert [p.shape for p in pyr] == [(16, 32, 3), (8, 16, 3), (4, 8, 3)]
    np.testing.assert_allclose(pyr[1], cv2.resize(pyr[0], (16, 8), interpolation=cv2.INTER_AREA))
    # exact halving with INTER_AREA is the 2x2 mean
    np.testing.assert_allclose(pyr[0], img.reshape(16, 2, 32, 2, 3).mean(axis=(1, 3)), atol=1e-6)


def test_sample_rng_deterministic():
    a = augment.sample_rng(3, 1, 7).random(4)
    np.testing.assert_array_equal(a, augment.sample_rng(3, 1, 7).random(4))
    assert not np.array_equal(a, augment.sample_rng(3, 2, 7).random(4))
    assert not np.array_equal(a, augment.sample_rng(3, 1, 8).random(4))


def test_flip_in_prepare_sample_updates_everything():
    rng0 = np.random.default_rng(4)
    frame = rng0.integers(0, 256, (10, 16, 3)).astype(np.uint8)
    depth = rng0.random((10, 16)).astype(np.float32)
    K = np.array([[10.0, 0, 7.0], [0, 10, 4.5], [0, 0, 1]])
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = [0.5, 0.1, -1.0]
    s = prepare_sample([frame, frame], K, 16, 10, rng=np.random.default_rng(0),
                       settings=augment.AugmentSettings(flip_prob=1.0, color_jitter=False),
                       depth=depth, poses=T)
    assert s.flipped
    np.testing.assert_array_equal(s.images[0], frame[:, ::-1].astype(np.float32) / 255)
    np.testing.assert_array_equal(s.depth_gt, depth[:, ::-1])
    assert s.K[0, 2] == pytest.approx(15 - 7.0)
    np.testing.assert_allclose(s.poses_gt[1, :3, 3], [-0.5, 0.1, -1.0])
