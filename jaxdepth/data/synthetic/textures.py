"""Appearance for the synthetic scenes: a mip-mapped texture atlas, photographs shipped with
scikit-image, periodic procedural noise, surface "looks" and Lambertian shading.

Every texture is stored as the 2x2 mirror tiling of a power-of-two source, so it is periodic
and addressing is a bit mask (no seams, no modulo). Lookups are trilinear (bilinear within a
mip level, linear between two), at a level chosen from the pixel footprint on the surface in
metres: distant surfaces are filtered instead of aliasing. Shading depends on the surface
normal and a fixed sun only, never on the viewing direction, so appearance is photometrically
consistent between views (the assumption self-supervised depth relies on).
"""
from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np
import skimage.data

PATTERN_NONE, PATTERN_WINDOWS, PATTERN_ROAD = 0, 1, 2
SOURCE_SIZE = 256           # every source texture is resampled to 256 x 256 texels
# Photographs bundled inside scikit-image's wheel (no download): name -> rotate 90 degrees
# (the brick photo has vertical courses).
PHOTOS = {"brick": True, "grass": False, "gravel": False, "coffee": False, "chelsea": False,
          "astronaut": False, "rocket": False}


@dataclasses.dataclass(frozen=True)
class TextureAtlas:
    """All mip levels of all textures in one (3, T) float32 texel table (channel planes).

    offset: (num_textures, levels) start of each level; size (num_textures, 2) source
    (width, height) in texels (one tile); the stored level 0 is twice that (mirror tiling)
    and level l is 2^-l of it. mean: (num_textures, 3) mean colour; names: per texture."""

    texels: np.ndarray
    offset: np.ndarray
    levels: int
    size: np.ndarray
    mean: np.ndarray
    names: tuple

    def index(self, name: str) -> int:
        if name not in self.names:
            raise KeyError(f"texture {name!r} not in atlas {self.names}")
        return self.names.index(name)


def build_atlas(images: dict) -> TextureAtlas:
    """images: name -> (h, w) or (h, w, 3) float in [0, 1], resampled to SOURCE_SIZE^2."""
    n = SOURCE_SIZE
    levels = int(np.log2(2 * n)) - 1               # down to 4 x 4 stored texels
    texels, offsets, means, total = [], [], [], 0
    for img in images.values():
        img = np.asarray(img, np.float32)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, -1)
        img = cv2.resize(img, (n, n), interpolation=cv2.INTER_AREA)
        means.append(img.reshape(-1, 3).mean(0))
        top = np.concatenate([img, img[:, ::-1]], 1)
        lv = np.ascontiguousarray(np.concatenate([top, top[::-1]], 0))
        offs = []
        for _ in range(levels):
            offs.append(total)
            texels.append(lv.reshape(-1, 3))
            total += lv.shape[0] * lv.shape[1]
            # Exact 2x2 averages of a periodic image stay periodic.
            lv = cv2.resize(lv, (lv.shape[1] // 2, lv.shape[0] // 2), interpolation=cv2.INTER_AREA)
        offsets.append(offs)
    k = len(offsets)
    return TextureAtlas(texels=np.ascontiguousarray(np.concatenate(texels).T),
                        offset=np.array(offsets, np.int64), levels=levels,
                        size=np.full((k, 2), n), mean=np.array(means, np.float32),
                        names=tuple(images))


def _bilinear(atlas, tex, x, y, lev):
    scale = np.ldexp(1.0, -lev)                     # 2^-level
    xs, ys = x * scale - 0.5, y * scale - 0.5       # texel centres at integer + 0.5
    x0, y0 = np.floor(xs), np.floor(ys)
    fx = (xs - x0).astype(np.float32)[:, None]
    fy = (ys - y0).astype(np.float32)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    w = (2 * SOURCE_SIZE) >> lev
    mask = w - 1                                    # periodic: index & (w - 1) == index mod w
    xa, xb = x0 & mask, (x0 + 1) & mask
    row_a, row_b = (y0 & mask) * w, ((y0 + 1) & mask) * w
    base = atlas.offset[tex][lev]
    ia, ib = base + row_a, base + row_b
    fx, fy = fx[:, 0], fy[:, 0]
    out = np.empty((len(x), 3), np.float32)
    for c in range(3):
        # Flat per-channel gathers: several times faster than gathering (n, 3) rows.
        p = atlas.texels[c]
        top = np.take(p, ia + xa) * (1 - fx) + np.take(p, ia + xb) * fx
        bot = np.take(p, ib + xa) * (1 - fx) + np.take(p, ib + xb) * fx
        out[:, c] = top * (1 - fy) + bot * fy
    return out


def sample(atlas: TextureAtlas, tex: int, x: np.ndarray, y: np.ndarray,
           footprint: np.ndarray) -> np.ndarray:
    """Trilinear lookup of texture `tex` at texel coordinates x, y (n,) (source tile = size
    texels; any range), footprint (n,) = pixel size in texels. Returns (n, 3) float32."""
    lod = np.clip(np.log2(np.maximum(footprint, 1.0)), 0.0, atlas.levels - 1)
    l0 = np.floor(lod).astype(np.int64)
    l1 = np.minimum(l0 + 1, atlas.levels - 1)
    f = (lod - l0).astype(np.float32)[:, None]
    return _bilinear(atlas, tex, x, y, l0) * (1 - f) + _bilinear(atlas, tex, x, y, l1) * f


def fractal_noise(size: int, beta: float, seed: int) -> np.ndarray:
    """(size, size) float32 noise in [0, 1], mean 0.5, with a 1/f^beta spectrum. Periodic by
    construction (filtered in the Fourier domain), so it tiles without seams."""
    rng = np.random.default_rng(seed)
    spec = np.fft.fft2(rng.standard_normal((size, size)))
    f = np.fft.fftfreq(size)
    k = np.hypot(f[:, None], f[None, :])
    k[0, 0] = np.inf                    # drop the mean instead of dividing by zero
    img = np.real(np.fft.ifft2(spec / k ** beta))
    img = (img - img.mean()) / (img.std() + 1e-12)
    return np.clip(0.5 + 0.17 * img, 0.0, 1.0).astype(np.float32)


def photo(name: str) -> np.ndarray:
    """A photograph bundled with scikit-image as float32 in [0, 1] (grey or RGB)."""
    if name not in PHOTOS:
        raise ValueError(f"photo: {name!r} is not one of the bundled photographs {sorted(PHOTOS)}")
    img = getattr(skimage.data, name)()
    if PHOTOS[name]:
        img = np.rot90(img)
    return np.ascontiguousarray(img, np.float32) / 255.0


@functools.lru_cache(maxsize=1)
def default_atlas() -> TextureAtlas:
    """The photographs plus procedural noise, built once per process."""
    images = {name: photo(name) for name in PHOTOS}
    images["noise_fine"] = fractal_noise(256, 0.6, 1)
    images["noise_mid"] = fractal_noise(256, 1.1, 2)
    images["noise_smooth"] = fractal_noise(256, 1.8, 3)
    return build_atlas(images)


@dataclasses.dataclass(frozen=True)
class Look:
    """Appearance of a surface. Albedo = base + gain * (texture - texture_mean), times
    (1 + detail_gain * (detail - 0.5)), then the pattern blended over it.

    tile: metres per texture repeat along (u, v); offset (metres) shifts the texture.
    pattern_params: windows (cell_u, cell_v, win_w, win_h, rows, frame) or road markings
    (lane_half, dash, gap, line_w, 0, 0). pattern_material: material id written where the
    pattern covers a pixel (-1 keeps the primitive's)."""

    texture: int
    tile: tuple = (1.0, 1.0)
    base: tuple = (0.5, 0.5, 0.5)
    gain: tuple = (0.5, 0.5, 0.5)
    offset: tuple = (0.0, 0.0)
    detail: int = -1
    detail_tile: float = 8.0
    detail_gain: float = 0.0
    pattern: int = PATTERN_NONE
    pattern_params: tuple = (0.0,) * 6
    pattern_colour: tuple = (0.1, 0.12, 0.15)
    pattern_material: int = -1


def look_table(looks) -> dict:
    """Stack a sequence of `Look` into arrays, one row per look, keyed by field name."""
    if not looks:
        return {}
    return {f.name: np.array([getattr(lk, f.name) for lk in looks])
            for f in dataclasses.fields(Look)}


def _coverage(dist, half, footprint):
    """Anti-aliased box coverage: the share of a pixel footprint inside |dist| < half."""
    return np.clip((half - np.abs(dist)) / footprint + 0.5, 0.0, 1.0)


def _hash01(i, j, salt):
    return np.modf(np.abs(np.sin(i * 12.9898 + j * 78.233 + salt * 37.719) * 43758.5453))[0]


def _windows(u, v, fp, p, glass_colour, normal_z, salt):
    """Grid of framed windows on vertical faces. p (n, 6) rows (cell_u, cell_v, win_w,
    win_h, rows, frame). Returns coverage (n,) and colour (n, 3)."""
    cu, cv, ww, wh, rows, frame = p.T
    i, j = np.floor(u / cu), np.floor(v / cv)
    du, dv = u - (i + 0.5) * cu, v - (j + 0.55) * cv
    keep = (j < rows) & (j >= 0) & (np.abs(normal_z) < 0.5)
    outer = _coverage(du, 0.5 * ww + frame, fp) * _coverage(dv, 0.5 * wh + frame, fp)
    inner = _coverage(du, 0.5 * ww, fp) * _coverage(dv, 0.5 * wh, fp)
    glass = glass_colour * (0.6 + 0.8 * _hash01(i, j, salt))[:, None]
    # Light frame around dark glass: the coverage-weighted mix of the two.
    col = glass * inner[:, None] + 0.8 * (outer - inner)[:, None]
    col = col / np.maximum(outer, 1e-6)[:, None]
    return np.where(keep, outer, 0.0), col


def _road_lines(u, v, fp, p):
    """Dashed centre line at v = 0 and solid lines at |v| = lane_half. p (n, 6)."""
    lane, dash, gap, lw = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    centre = _coverage(v, 0.5 * lw, fp) * _coverage(np.mod(u, dash + gap) - 0.5 * dash,
                                                     0.5 * dash, fp)
    return np.maximum(centre, _coverage(np.abs(v) - lane, 0.5 * lw, fp))


def _grouped(key):
    """Yield (value, indices) for each distinct value of key (n,) int."""
    order = np.argsort(key, kind="stable")
    vals, starts = np.unique(key[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for val, s, e in zip(vals, starts, ends):
        yield int(val), order[s:e]


def shade(scene, hits: dict, pixel_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Lambertian albedo * light for the `render.surface` hits of a Scene.
    pixel_angle: radians per pixel (sets the texture filter footprint). Returns colour (n, 3)
    float32 and material (n,) with pattern overrides (e.g. lane markings)."""
    lt, atlas = scene.look_table, scene.atlas
    k = hits["look"]
    d, normal, u, v = hits["dirs"], hits["normal"], hits["u"], hits["v"]
    dnorm = np.linalg.norm(d, axis=1)
    cos = np.abs(np.einsum("ni,ni->n", normal, d)) / dnorm
    # Isotropic filter between the minor and major footprint axes: sharper than major-axis
    # filtering at grazing angles, and still free of moire on the road.
    fp = np.maximum(hits["t"] * dnorm * pixel_angle / np.sqrt(np.maximum(cos, 0.02)), 1e-4)
    uu, vv = u + lt["offset"][k, 0], v + lt["offset"][k, 1]
    colour = np.empty((len(k), 3), np.float32)
    n_src = float(SOURCE_SIZE)
    for tid, m in _grouped(lt["texture"][k]):
        tu, tv = lt["tile"][k[m], 0], lt["tile"][k[m], 1]
        s = sample(atlas, tid, uu[m] / tu * n_src, -vv[m] / tv * n_src,
                   fp[m] * n_src / np.minimum(tu, tv))
        colour[m] = lt["base"][k[m]] + lt["gain"][k[m]] * (s - atlas.mean[tid])
    det = lt["detail"][k]
    has = np.flatnonzero(det >= 0)
    for tid, m in _grouped(det[has]):
        m = has[m]
        dt = lt["detail_tile"][k[m]]
        s = sample(atlas, tid, uu[m] / dt * n_src, vv[m] / dt * n_src, fp[m] * n_src / dt)
        colour[m] *= (1.0 + lt["detail_gain"][k[m]] * (s[:, 0] - 0.5))[:, None]
    material = hits["material"].copy()
    pat = lt["pattern"][k]
    for kind in (PATTERN_WINDOWS, PATTERN_ROAD):
        m = np.flatnonzero(pat == kind)
        if not len(m):
            continue
        p, pc = lt["pattern_params"][k[m]], lt["pattern_colour"][k[m]]
        if kind == PATTERN_WINDOWS:
            cover, pc = _windows(u[m], v[m], fp[m], p, pc, normal[m, 2], k[m])
        else:
            cover = _road_lines(u[m], v[m], fp[m], p)
        colour[m] = colour[m] * (1 - cover[:, None]) + pc * cover[:, None]
        pm = lt["pattern_material"][k[m]]
        over = (cover > 0.5) & (pm >= 0)
        material[m[over]] = pm[over]
    sun = np.asarray(scene.sun) / np.linalg.norm(scene.sun)
    light = 0.62 + 0.38 * np.clip(normal @ sun, 0.0, 1.0)
    return np.clip(colour * light[:, None].astype(np.float32), 0.0, 1.0), material


def sky_colour(scene, dirs: np.ndarray) -> np.ndarray:
    """(n, 3) world directions -> (n, 3) colour; depends on direction only (sky at infinity)."""
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    w = np.clip(dn[:, 2], 0.0, 1.0) ** 0.5
    col = (1 - w)[:, None] * np.asarray(scene.sky_horizon) \
        + w[:, None] * np.asarray(scene.sky_zenith)
    if scene.sky_clouds >= 0 and len(dn):
        # A cloud layer at infinity: texture indexed by the direction's intersection with z = 1.
        z = np.maximum(dn[:, 2], 0.02)
        c = sample(scene.atlas, scene.sky_clouds, dn[:, 0] / z * 90.0, dn[:, 1] / z * 90.0,
                   np.full(len(dn), 1.0))[:, 0]
        amount = np.clip((c - 0.45) * 2.5, 0.0, 1.0) * np.clip(dn[:, 2] * 8.0, 0.0, 1.0)
        col = col * (1 - amount[:, None]) + 0.97 * amount[:, None]
    return col
