"""The indoor rooms' ambiguous style (numpy): the pieces `indoor.build_room(...,
room_style="ambiguous")` adds to a furnished room, textureless structure that is not a
planar continuation of its surroundings. What they are and why: `indoor`'s module
docstring, "Room styles".
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxdepth.data.synthetic import walls as wl

DARK = ((0.13, 0.12, 0.11), (0.1, 0.11, 0.13), (0.14, 0.11, 0.09))   # dark paint / wood
PIECE_KINDS = ("door_jamb", "door_leaf", "blank_box", "dark_panel", "dark_furniture", "pillar")


class Piece(NamedTuple):
    """One box of the ambiguous style: what it is, its bounds, its albedo and the albedo of
    the surface right behind it (the cue photometry has to tell the two apart).
    kind: one of `PIECE_KINDS`, also the piece's material name (`indoor.MATERIALS`)."""
    kind: str
    lo: np.ndarray
    hi: np.ndarray
    albedo: tuple
    backdrop: tuple


def _nearly(rng, colour, lo=0.02, hi=0.05):
    """`colour` brighter or darker by U(lo, hi) of itself: a boundary barely visible."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    scaled = np.asarray(colour) * (1.0 + sign * rng.uniform(lo, hi))
    return tuple(float(c) for c in np.clip(scaled, 0.0, 1.0))


class _Pieces:
    """Adds pieces to a furnished room (`indoor._Room`: `box(lo, hi, look, material)`, its
    looks `lk` and its `furniture`). blank_walls: wall -> (colour, look) of the textureless walls;
    wall_colours: every wall's base colour; used: the wall intervals taken so far
    (`walls`)."""

    def __init__(self, room, rng, size, blank_walls, wall_colours, used):
        self.room, self.rng, self.size, self.used = room, rng, size, used
        self.blank_walls, self.wall_colours = blank_walls, wall_colours
        self.walls = tuple(sorted(blank_walls))
        self.pieces = []

    def add(self, kind, lo, hi, look, albedo, backdrop):
        self.room.box(lo, hi, look, kind)
        self.pieces.append(Piece(kind, lo, hi, tuple(float(c) for c in albedo),
                                 tuple(float(c) for c in backdrop)))

    def blank_look(self, colour):
        return self.room.lk.tiled("noise_smooth", 12.0, colour, 0.03, self.rng)

    def wall_slot(self, width, depth, z0, z1):
        """A free interval on a textureless wall whose box (out to `depth`, z0..z1) keeps
        5 cm from the furniture: (wall, a), or None."""
        slot = wl.wall_slot(self.rng, self.size, width, self.used, self.walls)
        if slot is None:
            return None
        wall, a = slot
        if wl.collides(*wl.wall_box(self.size, wall, a, a + width, 0.0, depth, z0, z1),
                       self.room.furniture, 0.05):
            self.used[wall].pop()
            return None
        return slot

    def door(self):
        """A door set back into a textureless wall: jambs and a lintel up to the ceiling in
        the wall's own look, 8-22 cm deep; the leaf 2 cm proud of the wall."""
        rng, size, H = self.rng, self.size, self.size[2]
        w, h, depth = rng.uniform(0.8, 0.95), rng.uniform(2.0, 2.1), rng.uniform(0.08, 0.22)
        jl, jr = rng.uniform(0.1, 0.5, 2)
        slot = self.wall_slot(jl + w + jr, depth, 0.0, H)
        if slot is None:
            return
        wall, a = slot
        colour, look = self.blank_walls[wall]
        a1, a2 = a + jl, a + jl + w
        for a0, b0, z0 in ((a, a1, 0.0), (a2, a2 + jr, 0.0), (a1, a2, h)):
            self.add("door_jamb", *wl.wall_box(size, wall, a0, b0, 0.0, depth, z0, H), look,
                     colour, colour)
        leaf = _nearly(rng, colour)
        self.add("door_leaf", *wl.wall_box(size, wall, a1, a2, 0.0, 0.02, 0.0, h),
                 self.blank_look(leaf), leaf, colour)

    def blank_box(self):
        """A low sofa / sideboard or a tall cabinet against a textureless wall."""
        rng = self.rng
        if rng.random() < 0.5:
            w, d, h = rng.uniform(1.0, 2.0), rng.uniform(0.5, 0.95), rng.uniform(0.45, 0.9)
        else:
            w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.35, 0.6), rng.uniform(1.2, 2.0)
        slot = self.wall_slot(w, d, 0.0, h)
        if slot is None:
            return
        wall, a = slot
        colour = self.blank_walls[wall][0]
        albedo = _nearly(rng, colour)
        self.add("blank_box", *wl.wall_box(self.size, wall, a, a + w, 0.0, d, 0.0, h),
                 self.blank_look(albedo), albedo, colour)

    def dark_corner(self):
        """Dark panels on both walls of a corner and dark furniture in it; panels and
        furniture shrink to the free wall at the corner (the furniture to no less than
        0.4 m)."""
        rng, size, used = self.rng, self.size, self.used
        dark = np.asarray(DARK[rng.integers(len(DARK))]) * rng.uniform(0.8, 1.3)
        bx, by, hb = rng.uniform(0.45, 0.75), rng.uniform(0.45, 0.75), rng.uniform(0.5, 1.3)
        la, lb = bx + rng.uniform(0.2, 0.6), by + rng.uniform(0.2, 0.6)
        hp = rng.uniform(1.2, size[2])
        for c in rng.permutation(len(wl.CORNERS)):
            (wa, ea), (wb, eb) = wl.CORNERS[c]
            fa, fb = wl.free_at_corner(size, wa, ea, used), wl.free_at_corner(size, wb, eb, used)
            ba, bb = min(bx, fa - 0.1), min(by, fb - 0.1)
            box = wl.wall_box(size, wa, *wl.corner_span(size, wa, ea, ba), 0.0, bb, 0.0, hb)
            if min(ba, bb) < 0.4 or wl.collides(*box, self.room.furniture, 0.05):
                continue
            panel = self.room.lk.tiled("noise_smooth", 6.0, dark, 0.04, rng)
            for wall, end, length in ((wa, ea, min(la, fa)), (wb, eb, min(lb, fb))):
                span = wl.corner_span(size, wall, end, length)
                used[wall].append(span)
                self.add("dark_panel", *wl.wall_box(size, wall, *span, 0.0, 0.02, 0.0, hp),
                         panel, dark, self.wall_colours[wall])
            albedo = _nearly(rng, dark, 0.03, 0.08)
            self.add("dark_furniture", *box,
                     self.room.lk.tiled("noise_smooth", 6.0, albedo, 0.04, rng), albedo, dark)
            return

    def pillar(self, free_standing: bool):
        """A floor-to-ceiling pillar by a textureless wall, 25-60 cm from it or engaged in
        it, 10 cm clear of the furniture."""
        rng, size = self.rng, self.size
        sa, sd = rng.uniform(0.3, 0.55, 2)
        gap = rng.uniform(0.25, 0.6) if free_standing else 0.0
        for _ in range(20):
            wall = self.walls[int(rng.integers(len(self.walls)))]
            a = rng.uniform(0.2, wl.span_of(size, wall) - 0.2 - sa)
            lo, hi = wl.wall_box(size, wall, a, a + sa, gap, gap + sd, 0.0, size[2])
            if not wl.collides(lo, hi, self.room.furniture, 0.1):
                colour = self.blank_walls[wall][0]
                albedo = _nearly(rng, colour)
                self.add("pillar", lo, hi, self.blank_look(albedo), albedo, colour)
                return


def add_pieces(room, rng, size, blank_walls, wall_colours, used) -> list:
    """Adds to a furnished room (see `_Pieces`) one or two door recesses, two or three blank
    boxes, one or two dark corners and then one or two pillars (the first free-standing),
    each where it finds room; returns the `Piece`s added, in the order of their boxes."""
    pieces = _Pieces(room, rng, size, blank_walls, wall_colours, used)
    for _ in range(1 + int(rng.random() < 0.5)):
        pieces.door()
    for _ in range(2 + int(rng.random() < 0.5)):
        pieces.blank_box()
    for _ in range(1 + int(rng.random() < 0.5)):
        pieces.dark_corner()
    for k in range(1 + int(rng.random() < 0.5)):
        pieces.pillar(free_standing=k == 0 or rng.random() < 0.5)
    return pieces.pieces
