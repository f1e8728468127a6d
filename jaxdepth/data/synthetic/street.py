"""Procedural street layout for the synthetic driving scenes (road frame: x along the road,
y left, z up, road surface z = 0; right-hand traffic, driving lanes |y| < LANE_EDGE).

Every size is in metres and drawn from `rng`, so a layout is deterministic from its seed.
Materials are passed in as a name -> id map (see `synthetic.MATERIALS`).
"""
from __future__ import annotations

import numpy as np

from jaxdepth.data.synthetic import render as sr
from jaxdepth.data.synthetic import textures as tx

LANE_EDGE = 3.2                 # solid line between the driving lanes and the parking strips
SEGMENT = 20.0                  # kerbs and sidewalks are cut into pieces this long (culling)
BRICKS = ((0.55, 0.28, 0.21), (0.62, 0.44, 0.3), (0.5, 0.33, 0.27), (0.66, 0.6, 0.52))
PASTELS = ((0.82, 0.78, 0.66), (0.72, 0.78, 0.8), (0.86, 0.74, 0.66), (0.76, 0.8, 0.7),
           (0.9, 0.88, 0.84))
CAR_PAINT = ((0.7, 0.1, 0.08), (0.1, 0.2, 0.5), (0.8, 0.8, 0.82), (0.15, 0.15, 0.16),
             (0.45, 0.47, 0.5), (0.9, 0.85, 0.3), (0.2, 0.35, 0.25))
PHOTOS = ("coffee", "chelsea", "astronaut", "rocket")


class _Looks:
    """Look factory over one atlas: colour + contrast -> base / gain."""

    def __init__(self, b: sr.SceneBuilder, atlas: tx.TextureAtlas):
        self.b, self.atlas = b, atlas

    def tiled(self, texture: str, tile, colour, contrast, rng=None, **kw) -> int:
        k = self.atlas.index(texture)
        mean = float(self.atlas.mean[k].mean())
        colour = np.asarray(colour, float)
        off = tuple(rng.uniform(0, 50, 2)) if rng is not None else (0.0, 0.0)
        tile = (tile, tile) if np.isscalar(tile) else tuple(tile)
        return self.b.add_look(tx.Look(texture=k, tile=tile, base=tuple(colour),
                                       gain=tuple(contrast * colour / mean), offset=off, **kw))

    def photo(self, name: str, width: float, height: float) -> int:
        """A photograph stretched once over a face of width x height metres."""
        k = self.atlas.index(name)
        m = tuple(self.atlas.mean[k])
        return self.b.add_look(tx.Look(texture=k, tile=(width, height), base=m,
                                       gain=(1.0, 1.0, 1.0), offset=(0.0, -height)))


def _car(b, obj, x, y, length, width, paint, looks, mat):
    """Body, glass cabin and two wheel blocks, in object `obj`'s frame centred at (x, y)."""
    L, W = length, width
    b.add_box((x - L / 2, y - W / 2, 0.28), (x + L / 2, y + W / 2, 0.95), mat, paint, obj)
    b.add_box((x - 0.36 * L, y - W / 2 + 0.08, 0.95), (x + 0.16 * L, y + W / 2 - 0.08, 1.45),
              mat, looks["glass"], obj)
    for ax in (x - L / 2 + 0.78, x + L / 2 - 0.78):
        b.add_box((ax - 0.32, y - W / 2 - 0.02, 0.0), (ax + 0.32, y + W / 2 + 0.02, 0.64), mat,
                  looks["tyre"], obj)


def _span(side, a, b):
    """y interval between distances a and b from the road axis on `side` (+1 left, -1 right)."""
    return tuple(sorted((side * a, side * b)))


def _facade(b, rng, lk, mats, side, x, y_f):
    """One building starting at x on `side`; returns its width."""
    cells, cell_u = int(rng.integers(3, 9)), rng.uniform(2.6, 3.6)
    width, floors = cells * cell_u, int(rng.integers(2, 6))
    height = 3.0 * floors + rng.uniform(0.4, 1.2)
    setback = rng.uniform(0.0, 0.8)
    y0, y1 = _span(side, y_f + setback, y_f + setback + rng.uniform(8.0, 14.0))
    if rng.random() < 0.35:
        look = lk.tiled("noise_smooth", 14.0, PASTELS[rng.integers(len(PASTELS))], 0.05, rng)
        b.add_box((x, y0, 0.0), (x + width, y1, height), mats["facade_blank"], look)
        return width
    windows = dict(pattern=tx.PATTERN_WINDOWS, pattern_colour=(0.1, 0.13, 0.17),
                   pattern_params=(cell_u, 3.0, rng.uniform(1.0, 1.5), rng.uniform(1.3, 1.7),
                                   floors, 0.09))
    if rng.random() < 0.6:
        look = lk.tiled("brick", 1.0, BRICKS[rng.integers(len(BRICKS))], 0.9, rng, **windows)
    else:
        look = lk.tiled("noise_fine", 2.5, PASTELS[rng.integers(len(PASTELS))], 0.6, rng,
                        detail=lk.atlas.index("noise_smooth"), detail_tile=9.0,
                        detail_gain=0.3, **windows)
    b.add_box((x, y0, 0.0), (x + width, y1, height), mats["facade_textured"], look)
    if rng.random() < 0.35 and width > 5.0:
        bw, bh = rng.uniform(2.4, 3.6), rng.uniform(1.6, 2.4)
        bx = x + rng.uniform(0.5, width - bw - 0.5)
        face = y_f + setback
        p0, p1 = _span(side, face - 0.08, face + 0.01)
        b.add_box((bx, p0, 0.6), (bx + bw, p1, 0.6 + bh), mats["billboard"],
                  lk.photo(PHOTOS[rng.integers(len(PHOTOS))], bw, bh))
    return width


def _gap(b, rng, lk, mats, side, x, y_f):
    """A gap between buildings with a blank wall or a hedge, sometimes a tree behind."""
    width = rng.uniform(4.0, 12.0)
    if rng.random() < 0.5:
        y0, y1 = _span(side, y_f, y_f + 0.3)
        b.add_box((x, y0, 0.0), (x + width, y1, rng.uniform(2.2, 3.2)), mats["wall_blank"],
                  lk.tiled("noise_smooth", 16.0, (0.64, 0.63, 0.6), 0.04, rng))
    else:
        y0, y1 = _span(side, y_f, y_f + 1.2)
        b.add_box((x, y0, 0.0), (x + width, y1, rng.uniform(1.2, 1.8)), mats["vegetation"],
                  lk.tiled("grass", 1.2, (0.2, 0.34, 0.14), 0.9, rng))
    if rng.random() < 0.6:
        _tree(b, rng, lk, mats, x + width / 2, side * (y_f + rng.uniform(3.0, 6.0)))
    return width


def _tree(b, rng, lk, mats, x, y):
    h = rng.uniform(2.5, 3.3)
    b.add_cylinder((x, y), rng.uniform(0.14, 0.22), 0.0, h, mats["tree_trunk"],
                   lk.tiled("gravel", 0.6, (0.3, 0.23, 0.16), 0.6, rng))
    b.add_cylinder((x, y), rng.uniform(1.1, 1.9), h - 0.3, h + rng.uniform(2.0, 3.0),
                   mats["vegetation"], lk.tiled("grass", 1.0, (0.18, 0.32, 0.12), 1.0, rng))


def _pole(b, rng, lk, mats, side, x, y):
    h = rng.uniform(5.5, 7.0)
    look = lk.tiled("noise_fine", 1.0, (0.45, 0.46, 0.48), 0.3, rng)
    b.add_cylinder((x, y), 0.09, 0.0, h, mats["pole"], look)
    y0, y1 = _span(side, abs(y) - 1.6, abs(y))
    b.add_box((x - 0.05, y0, h - 0.12), (x + 0.05, y1, h), mats["pole"], look)
    y0, y1 = _span(side, abs(y) - 1.7, abs(y) - 1.1)
    b.add_box((x - 0.15, y0, h - 0.3), (x + 0.15, y1, h - 0.1), mats["pole"], look)


def _sign(b, rng, lk, mats, x, y):
    look = lk.tiled("noise_fine", 1.0, (0.5, 0.5, 0.52), 0.3, rng)
    b.add_cylinder((x, y), 0.04, 0.0, 2.6, mats["pole"], look)
    colour = ((0.85, 0.12, 0.1), (0.1, 0.25, 0.7), (0.92, 0.9, 0.85))[rng.integers(3)]
    b.add_box((x - 0.03, y - 0.32, 2.0), (x + 0.03, y + 0.32, 2.64), mats["sign"],
              lk.tiled("noise_fine", 0.7, colour, 0.15, rng))


def _side(b, rng, lk, mats, side, x_min, x_max):
    road_half = rng.uniform(5.2, 6.0)               # kerb line
    walk = rng.uniform(2.2, 4.0)
    y_k, y_f = road_half + 0.25, road_half + 0.25 + walk
    kerb = lk.tiled("gravel", 0.7, (0.56, 0.56, 0.54), 0.5, rng)
    pave = lk.tiled("brick", 1.3, (0.5, 0.49, 0.46), 0.6, rng)
    for xs in np.arange(x_min, x_max, SEGMENT):
        y0, y1 = _span(side, road_half, y_k)
        b.add_box((xs, y0, 0.0), (xs + SEGMENT, y1, 0.14), mats["kerb"], kerb)
        y0, y1 = _span(side, y_k, y_f + 0.3)
        b.add_box((xs, y0, 0.0), (xs + SEGMENT, y1, 0.12), mats["sidewalk"], pave)
    x = x_min
    while x < x_max:
        x += (_gap if rng.random() < 0.18 else _facade)(b, rng, lk, mats, side, x, y_f)
    x = x_min + rng.uniform(0, 20)
    while x < x_max:
        _pole(b, rng, lk, mats, side, x, side * (road_half + 0.55))
        if rng.random() < 0.4:
            _sign(b, rng, lk, mats, x + rng.uniform(6, 12), side * (road_half + 0.45))
        if walk > 2.6 and rng.random() < 0.7:
            _tree(b, rng, lk, mats, x + rng.uniform(13, 18), side * (road_half + 1.6))
        x += rng.uniform(24.0, 36.0)
    x = x_min
    while x < x_max:
        length = rng.uniform(3.8, 4.8)
        if rng.random() < 0.6:
            paint = lk.tiled("noise_mid", 2.0, CAR_PAINT[rng.integers(len(CAR_PAINT))], 0.12, rng)
            _car(b, 0, x + length / 2, side * (road_half - 1.05), length, rng.uniform(1.7, 1.9),
                 paint, _car_parts(lk, rng), mats["car"])
        x += length + rng.uniform(0.8, 6.0)


def _car_parts(lk, rng):
    return dict(glass=lk.tiled("noise_mid", 1.5, (0.12, 0.14, 0.17), 0.3, rng),
                tyre=lk.tiled("noise_fine", 0.8, (0.06, 0.06, 0.065), 0.3, rng))


def build_street(rng, atlas: tx.TextureAtlas, *, x_min: float, x_max: float,
                 camera_speed: float, duration: float, materials: dict,
                 lane_y: float) -> sr.Scene:
    """Street along x in [x_min, x_max] with traffic for a camera driving lane y = lane_y at
    about camera_speed for `duration` seconds from x = 0."""
    b = sr.SceneBuilder(atlas)
    lk = _Looks(b, atlas)
    road = lk.tiled("gravel", 1.6, (0.3, 0.3, 0.31), 0.35, None,
                    detail=atlas.index("noise_smooth"), detail_tile=9.0, detail_gain=0.45,
                    pattern=tx.PATTERN_ROAD, pattern_params=(LANE_EDGE, 3.0, 6.0, 0.15, 0, 0),
                    pattern_colour=(0.86, 0.86, 0.82),
                    pattern_material=materials["lane_marking"])
    b.add_plane((0, 0, 1), 0.0, materials["road"], road, (1, 0, 0), (0, 1, 0))
    for side in (1.0, -1.0):
        _side(b, rng, lk, materials, side, x_min, x_max)
    moving = materials["car_moving"]
    if rng.random() < 0.85:   # a car ahead at about the camera's speed: the "holes" case
        obj = b.add_object((rng.uniform(12.0, 25.0), lane_y, 0.0), 0.0,
                           (camera_speed + rng.uniform(0.1, 0.6), 0.0, 0.0))
        paint = lk.tiled("noise_mid", 2.0, CAR_PAINT[rng.integers(len(CAR_PAINT))], 0.12, rng)
        _car(b, obj, 0.0, 0.0, rng.uniform(3.9, 4.6), 1.8, paint, _car_parts(lk, rng), moving)
    x = rng.uniform(15.0, 40.0)
    while x < x_max + 12.0 * duration:   # oncoming traffic in the other lane
        speed = rng.uniform(8.0, 12.0)
        obj = b.add_object((x, -lane_y, 0.0), np.pi, (-speed, 0.0, 0.0))
        paint = lk.tiled("noise_mid", 2.0, CAR_PAINT[rng.integers(len(CAR_PAINT))], 0.12, rng)
        _car(b, obj, 0.0, 0.0, rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9), paint,
             _car_parts(lk, rng), moving)
        x += rng.uniform(25.0, 70.0)
    b.set_sky(clouds=atlas.index("noise_smooth"),
              sun=(rng.uniform(-0.5, 0.5), rng.uniform(0.2, 0.6), 0.8))
    return b.build()
