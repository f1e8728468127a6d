"""Where boxes go along the walls of a box room [0, L] x [0, W] (numpy): the indoor
generator's furniture (`indoor`) and its ambiguous style's pieces (`ambiguous`).

Walls are numbered 0 (y = 0), 1 (y = W), 2 (x = 0), 3 (x = L). A position along a wall is
`a`, which runs along x on walls 0 and 1 and along y on walls 2 and 3; `d` is the distance
out from the wall into the room. `used` maps each wall to the intervals [a0, a1] taken so
far.
"""
from __future__ import annotations

import numpy as np

# The (wall, end) pairs meeting at each corner; end 0 is a = 0 along the wall, 1 is a = span.
CORNERS = (((0, 0), (2, 0)), ((0, 1), (3, 0)), ((1, 0), (2, 1)), ((1, 1), (3, 1)))


def span_of(size, wall: int) -> float:
    """The length of `wall` (L for walls 0 and 1, W for 2 and 3)."""
    return float(size[0] if wall < 2 else size[1])


def wall_slot(rng, size, width, used, walls=(0, 1, 2, 3)):
    """A free place along one of `walls` for a piece `width` wide: returns (wall, a), the
    piece spanning [a, a + width] (recorded in `used`), or None after 20 draws. Keeps 0.2 m
    to the corners and 0.1 m from the intervals already `used` on that wall."""
    for _ in range(20):
        wall = walls[int(rng.integers(len(walls)))]
        span = span_of(size, wall)
        if width > span - 0.4:
            continue
        a = rng.uniform(0.2, span - 0.2 - width)
        if any(a < u1 + 0.1 and a + width > u0 - 0.1 for u0, u1 in used[wall]):
            continue
        used[wall].append((a, a + width))
        return wall, a
    return None


def wall_box(size, wall, a0, a1, d0, d1, z0, z1):
    """(lo (3,), hi (3,)) of the box spanning [a0, a1] along `wall`, [d0, d1] out from it
    and [z0, z1] in height."""
    L, W = size[:2]
    if wall == 0:
        lo, hi = (a0, d0), (a1, d1)
    elif wall == 1:
        lo, hi = (a0, W - d1), (a1, W - d0)
    elif wall == 2:
        lo, hi = (d0, a0), (d1, a1)
    else:
        lo, hi = (L - d1, a0), (L - d0, a1)
    return np.array([lo[0], lo[1], z0], float), np.array([hi[0], hi[1], z1], float)


def corner_span(size, wall, end, length):
    """The interval [a0, a1] along `wall` covering `length` from the corner at `end`."""
    span = span_of(size, wall)
    return (0.0, length) if end == 0 else (span - length, span)


def free_at_corner(size, wall, end, used) -> float:
    """How far along `wall` from the corner at `end` no used interval comes within 0.1 m."""
    span = span_of(size, wall)
    return min([span] + [(u0 if end == 0 else span - u1) - 0.1 for u0, u1 in used[wall]])


def collides(lo, hi, furniture, clearance) -> bool:
    """The box [lo, hi] comes within `clearance` of a box of `furniture` [(lo, hi)] (per
    axis; floor coverings under 5 cm excepted, which the camera may cross too)."""
    return any(fhi[2] >= 0.05 and np.all(lo < fhi + clearance) and np.all(hi > flo - clearance)
               for flo, fhi in furniture)
