"""Image resizing and training augmentation in numpy / OpenCV (no jax).

Resizing: downscaling uses `cv2.INTER_AREA` (an antialiasing box filter; on KITTI-like
textures it is the OpenCV filter closest to Monodepth2's PIL Lanczos, ~3 grey levels mean
absolute difference at 1242x375 -> 640x192, where `INTER_LANCZOS4` aliases), upscaling
`cv2.INTER_LINEAR`; label maps (depth, ids) use pixel-centred nearest neighbour. The pyramid is
cascaded: scale s is resized from scale s - 1.

Colour jitter follows torchvision's `ColorJitter` on float images: brightness multiplies,
contrast blends with the image's mean grey, saturation blends with the per-pixel grey, hue
rotates H in HSV; the four operations run in a random order. One draw per sample is applied to
all its frames (Monodepth2's intent). Geometric augmentations (flip, zoom) update K in the
pixel-centre convention (centres at integers).
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence, Tuple

import cv2
import numpy as np

GREY_WEIGHTS = np.array([0.2989, 0.587, 0.114], np.float32)  # ITU-R 601-2, as torchvision


@dataclasses.dataclass(frozen=True)
class AugmentSettings:
    """Training augmentation (Monodepth2 defaults; zoom off)."""

    color_jitter: bool = True
    color_jitter_prob: float = 0.5
    brightness: Tuple[float, float] = (0.8, 1.2)
    contrast: Tuple[float, float] = (0.8, 1.2)
    saturation: Tuple[float, float] = (0.8, 1.2)
    hue: Tuple[float, float] = (-0.1, 0.1)
    flip: bool = True
    flip_prob: float = 0.5
    zoom_prob: float = 0.0
    zoom_range: Tuple[float, float] = (0.5, 1.0)


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of one sample: a function of (seed, epoch, index) only, so data are
    reproducible whatever the thread scheduling."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence((seed, epoch, index))))


# ----------------------------------------------------------------------------- resizing

def resize_image(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H0, W0, C) uint8 / float32 -> (height, width, C); INTER_AREA down, INTER_LINEAR up."""
    h0, w0 = image.shape[:2]
    if (h0, w0) == (height, width):
        return image
    down = width <= w0 and height <= h0
    out = cv2.resize(image, (width, height),
                     interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)
    return out.reshape((height, width) + image.shape[2:])


def resize_nearest(label: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H0, W0) label map (depth, ids) -> (height, width), pixel-centred nearest neighbour.

    Interpolating depth or ids would invent values across object boundaries.
    """
    if label.shape[:2] == (height, width):
        return label
    ys = np.minimum(((np.arange(height) + 0.5) * label.shape[0] / height).astype(np.int64),
                    label.shape[0] - 1)
    xs = np.minimum(((np.arange(width) + 0.5) * label.shape[1] / width).astype(np.int64),
                    label.shape[1] - 1)
    return label[ys[:, None], xs[None, :]]


def build_pyramid(image: np.ndarray, num_scales: int = 3) -> Tuple[np.ndarray, ...]:
    """(H, W, 3) -> images at scales 1..num_scales, (H / 2^s, W / 2^s, 3), cascaded."""
    out, cur = [], image
    for s in range(1, num_scales + 1):
        cur = resize_image(cur, image.shape[1] // 2 ** s, image.shape[0] // 2 ** s)
        out.append(cur)
    return tuple(out)


# ----------------------------------------------------------------------------- colour

class ColorJitterParams(NamedTuple):
    """One jitter draw: `order` is a permutation of (0 brightness, 1 contrast, 2 saturation,
    3 hue)."""

    order: Tuple[int, ...]
    brightness: float
    contrast: float
    saturation: float
    hue: float


def sample_color_jitter(rng: np.random.Generator,
                        settings: AugmentSettings = AugmentSettings()) -> ColorJitterParams:
    """Draws order and factors as torchvision's ColorJitter.get_params (uniform ranges)."""
    order = tuple(int(i) for i in rng.permutation(4))
    return ColorJitterParams(order, float(rng.uniform(*settings.brightness)),
                             float(rng.uniform(*settings.contrast)),
                             float(rng.uniform(*settings.saturation)),
                             float(rng.uniform(*settings.hue)))


def rgb_to_grey(image: np.ndarray) -> np.ndarray:
    """(..., 3) -> (...,) luma with torchvision's weights."""
    return image @ GREY_WEIGHTS


def _blend(image, other, factor):
    return np.clip(factor * image + (1.0 - factor) * other, 0.0, 1.0).astype(np.float32)


def adjust_brightness(image: np.ndarray, factor: float) -> np.ndarray:
    """(..., H, W, 3) float in [0, 1]: factor * image, clipped."""
    return _blend(image, 0.0, factor)


def adjust_contrast(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend with the mean grey of each image (mean over H, W of the luma)."""
    mean = rgb_to_grey(image).mean(axis=(-2, -1), keepdims=True)[..., None]
    return _blend(image, mean, factor)


def adjust_saturation(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend with the per-pixel grey: 0 gives a grey image, 1 the input."""
    return _blend(image, rgb_to_grey(image)[..., None], factor)


def rgb_to_hsv(image: np.ndarray) -> np.ndarray:
    """(..., 3) RGB in [0, 1] -> HSV with H in [0, 1) (a turn), S, V in [0, 1].

    Grey pixels (max == min) get H = S = 0 instead of dividing by a zero chroma.
    """
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    maxc, minc = image.max(axis=-1), image.min(axis=-1)
    chroma = maxc - minc
    grey = chroma == 0
    s = chroma / np.where(grey, 1.0, maxc)
    div = np.where(grey, 1.0, chroma)
    rc, gc, bc = (maxc - r) / div, (maxc - g) / div, (maxc - b) / div
    h = np.where(maxc == r, bc - gc, np.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = np.mod(h / 6.0, 1.0)
    return np.stack([h, s, maxc], axis=-1).astype(np.float32)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """Inverse of `rgb_to_hsv` (H taken modulo 1)."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    h6 = np.mod(h, 1.0) * 6.0
    sector = np.floor(h6)
    f = h6 - sector
    sector = sector.astype(np.int64) % 6
    p = np.clip(v * (1.0 - s), 0.0, 1.0)
    q = np.clip(v * (1.0 - s * f), 0.0, 1.0)
    t = np.clip(v * (1.0 - s * (1.0 - f)), 0.0, 1.0)
    r = np.choose(sector, (v, q, p, p, t, v))
    g = np.choose(sector, (t, v, v, q, p, p))
    b = np.choose(sector, (p, p, t, v, v, q))
    return np.stack([r, g, b], axis=-1).astype(np.float32)


def adjust_hue(image: np.ndarray, shift: float) -> np.ndarray:
    """Rotates the hue by `shift` turns: hsv_to_rgb(rgb_to_hsv(image) + (shift, 0, 0)).

    Computed without materialising S: a hue rotation keeps max and min of each pixel, and the
    HSV -> RGB map is channel = min + chroma * w_c(H) with triangular w_c, so only H (in
    sixths, per channel plane) is needed. ~7x faster than the round trip.
    """
    r, g, b = np.moveaxis(np.asarray(image, np.float32), -1, 0).copy()  # contiguous planes
    maxc = np.maximum(np.maximum(r, g), b)
    minc = np.minimum(np.minimum(r, g), b)
    chroma = maxc - minc
    # Grey pixels (chroma 0) have no hue; any finite value works since chroma * w = 0.
    inv = 1.0 / np.where(chroma > 0, chroma, 1.0)
    h6 = np.where(maxc == r, (g - b) * inv,
                  np.where(maxc == g, (b - r) * inv + 2.0, (r - g) * inv + 4.0))
    h6 += 6.0 * shift
    np.mod(h6, 6.0, out=h6)
    w_r = np.clip(np.abs(h6 - 3.0) - 1.0, 0.0, 1.0)
    w_g = np.clip(2.0 - np.abs(h6 - 2.0), 0.0, 1.0)
    w_b = np.clip(2.0 - np.abs(h6 - 4.0), 0.0, 1.0)
    return np.stack([minc + chroma * w_r, minc + chroma * w_g, minc + chroma * w_b],
                    axis=-1).astype(np.float32, copy=False)


def apply_color_jitter(images: np.ndarray, params: ColorJitterParams) -> np.ndarray:
    """(..., H, W, 3) float32 in [0, 1] -> jittered copy; the same params for every image,
    each op in `params.order` (contrast uses each image's own mean grey, as per-image calls)."""
    out = images.astype(np.float32, copy=True)
    for op in params.order:
        if op == 0:
            out = adjust_brightness(out, params.brightness)
        elif op == 1:
            out = adjust_contrast(out, params.contrast)
        elif op == 2:
            out = adjust_saturation(out, params.saturation)
        else:
            out = adjust_hue(out, params.hue)
    return out


# ----------------------------------------------------------------------------- geometry

MIRROR_X = np.diag([-1.0, 1.0, 1.0, 1.0])


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """K of the horizontally flipped image: x' = W - 1 - x, so cx' = W - 1 - cx.

    Together with mirrored points (X -> -X) this reproduces the flipped image exactly. For a
    centred principal point (cx = (W - 1) / 2) K is unchanged, which is the assumption behind
    Monodepth2 leaving K alone when it flips.
    """
    out = np.array(K, dtype=np.float64, copy=True)
    out[..., 0, 2] = (width - 1) - out[..., 0, 2]
    out[..., 0, 1] = -out[..., 0, 1]
    return out


def mirror_poses(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid motions of the mirrored world (X -> -X): M T M."""
    return MIRROR_X @ T @ MIRROR_X


def flip_horizontal(images: np.ndarray) -> np.ndarray:
    """(..., H, W, C) -> mirrored along W (contiguous copy)."""
    return np.ascontiguousarray(images[..., ::-1, :])


def crop_window(height: int, width: int, frac_x: float, frac_y: float):
    """(x0, y0, w_crop, h_crop) of `zoom_crop`'s centre crop of an (height, width) image:
    w_crop = round(frac_x W) clipped to [1, W], x0 = (W - w_crop) // 2 (likewise y)."""
    cw = int(np.clip(round(frac_x * width), 1, width))
    ch = int(np.clip(round(frac_y * height), 1, height))
    return (width - cw) // 2, (height - ch) // 2, cw, ch


def zoom_crop(images: np.ndarray, K: np.ndarray, frac_x: float, frac_y: float,
              labels: Sequence[np.ndarray] = ()):
    """Centre-crops fractions (frac_x, frac_y) of every frame and resizes back to (H, W).

    images: (F, H, W, C); K: (3, 3) of those frames; labels: (H, W) maps resized with nearest
    neighbour. The crop is rounded to whole pixels and K uses the realised fractions:
    fx' = fx W / w_crop, cx' = (cx - x0 + 0.5) W / w_crop - 0.5 (likewise y).
    Returns (images, K, labels).
    """
    height, width = images.shape[-3:-1]
    x0, y0, cw, ch = crop_window(height, width, frac_x, frac_y)
    out = np.stack([resize_image(np.ascontiguousarray(f[y0:y0 + ch, x0:x0 + cw]), width, height)
                    for f in images])
    sx, sy = width / cw, height / ch
    A = np.array([[sx, 0.0, (0.5 - x0) * sx - 0.5], [0.0, sy, (0.5 - y0) * sy - 0.5],
                  [0.0, 0.0, 1.0]])
    new_labels = [resize_nearest(lab[y0:y0 + ch, x0:x0 + cw], width, height) for lab in labels]
    return out, A @ np.asarray(K, np.float64), new_labels


def zoom(images: np.ndarray, K: np.ndarray, rng: np.random.Generator, p: float = 0.5,
         scale_range: Tuple[float, float] = (0.5, 1.0), labels: Sequence[np.ndarray] = ()):
    """Zoom augmentation (Jiang et al., DaB-Net): with probability p, keep-fractions
    s_x, s_y ~ U(scale_range) per axis, centre crop of all frames, resize back, K updated.

    images: (F, H, W, C) uint8 / float32; K: (3, 3). Returns (images, K, labels, fractions)
    with fractions = (s_x, s_y) as drawn, or None when no zoom was applied.
    """
    u, sx, sy = rng.random(), rng.uniform(*scale_range), rng.uniform(*scale_range)
    if u >= p:
        return images, np.asarray(K, np.float64), list(labels), None
    out, K2, labs = zoom_crop(images, K, sx, sy, labels)
    return out, K2, labs, (float(sx), float(sy))
