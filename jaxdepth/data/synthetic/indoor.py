"""Procedural indoor scenes written in the ScanNet SensReader export layout (numpy + OpenCV).

A room is a box (floor, four walls, ceiling as 10 cm slabs around the interior, each with
its own look) furnished along its walls: a bed or sofa, a wardrobe, a desk on four legs, a
chair, shelves, a rug, and posters showing photographs. Some surfaces are nearly
textureless on purpose (the ceiling, one or two walls, a plain cabinet). A hand-held camera
drifts at 1-2 cm per frame through the free middle of the room, turning slowly (about
0.5 degrees per frame) and bobbing slightly, so that for every 10th frame the frames 3-8
steps before and after it satisfy the VDN source rule (5-10 cm, <= 5 degrees;
`scannet.select_sources`). Images and exact depth come from `render`.

Layout under `out_dir` (what `jaxdepth.data.scannet` reads):

    <scene>/color/<i>.jpg                 colour (JPEG quality 95), width x height
    <scene>/depth/<i>.png                 uint16 millimetres, same grid and K as colour
    <scene>/pose/<i>.txt                  4 x 4 camera-to-world (x right, y down, z forward)
    <scene>/material/<i>.png              uint8 surface ids (`MATERIALS`), colour grid; not
                                          in ScanNet: jaxdepth's synthetic rooms only
    <scene>/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4 x 4 (K padded)
    <scene>/intrinsic/extrinsic_color.txt, extrinsic_depth.txt   identities (as SensReader)
    <scene>/<scene>_vh_clean_2.ply        ground-truth mesh (metres, world frame)
    splits/scannetv2_train.txt, splits/scannetv2_val.txt          scene lists

The mesh is the analytic room surface (room interior and furniture boxes, subdivided to
<= 10 cm edges) restricted to the triangles whose centroid some frame sees (ScanNet's
vh_clean_2 meshes are reconstructions from the scan, so they hold only observed surface);
the depth of every frame, back-projected with its pose, lies on it up to the 1 mm
quantisation of the PNG. World frame: z up, floor z = 0, room interior [0, L] x [0, W] x
[0, Hc].

Room styles (`ROOM_STYLES`, the `room_style` argument of `build_room`, `write_scene` and
`write_indoor_dataset`): "plain", the default, writes the rooms above, byte for byte the
files written before the styles existed (the README's indoor table was measured on them);
"ambiguous" adds textureless structure that is not a planar continuation of its
surroundings (`ambiguous.Piece`).

In a plain room the textureless surfaces are planar continuations of what surrounds them
(a blank wall, the ceiling): smoothness fills them in correctly from their edges, so the
errors of photometric depth lie elsewhere. Real rooms also hold blank surfaces whose depth
the image does not tell: a cabinet painted like the wall behind it, a pillar, a door set
back in its frame, a dim corner. The ambiguous style paints the walls and adds such pieces,
their sizes and places drawn from the seed, so that photometric ambiguity produces real
depth errors there: where uncertainty should mark that photometry cannot decide (VDN's
claim: masking uncertain pixels before TSDF fusion raises reconstruction precision).

- Every wall but a brick feature wall is painted textureless, each in its own colour (the
  plain room paints one or two and wallpapers the others).
- Up to two door recesses in a textureless wall: the wall around the door thickened by
  8-22 cm up to the ceiling, in the wall's own look; the leaf 2 cm proud of the wall, its
  colour 2-5 % off the wall's.
- Up to three blank boxes against a textureless wall, 2-5 % off its colour: a low sofa or
  sideboard (0.45-0.9 m high) or a tall cabinet (1.2-2 m).
- Up to two dark corners: both walls panelled dark (albedo about 0.1-0.18) from the floor
  to 1.2 m or more, and a dark armchair or cabinet in the corner 3-8 % off the panels (the
  renderer casts no shadows, so a dim corner is a low albedo here).
- Up to two floor-to-ceiling pillars (30-55 cm square) by a textureless wall, 2-5 % off
  its colour: the first free-standing 25-60 cm from the wall (the wall shows behind it), the
  second free-standing or engaged in the wall.

Physical plausibility alone sets these ranges: nothing is placed with the camera or any
method in mind, and a piece that finds no free place is left out. 2-5 % of a wall's albedo
is a few grey levels of the 8-bit image, so a boundary between faces of one orientation is
barely visible; faces of different orientation still differ in shading, as in a real room.
Every piece is a furniture box, so the ground-truth mesh holds it and the camera keeps its
0.45 m from it, pillars included. The pieces are drawn from a generator spawned off the
room's (`Generator.spawn` does not advance it), and painting a wall takes the draws its
wallpaper took: an ambiguous room's furniture, posters and camera path (unless a piece
blocks it) are those of the plain room of the same seed, so the two styles form matched
pairs.

Material ids (`MATERIALS`, `MATERIAL_IDS`) label what each pixel shows, for scoring by
surface: the walls (blank / textured), floor, ceiling, furniture (textured / blank), posters,
rugs and each kind of ambiguous piece (`ambiguous.PIECE_KINDS`). They are labels only: the
renderer's colours do not depend on them, so adding them left every other file's bytes as
they were.
"""
from __future__ import annotations

import os
import time as _time
from typing import TYPE_CHECKING

import cv2
import numpy as np
import tqdm

from jaxdepth.data.synthetic import ambiguous
from jaxdepth.data.synthetic import kitti_files as kf
from jaxdepth.data.synthetic import render as sr
from jaxdepth.data.synthetic import textures as tx
from jaxdepth.data.synthetic import walls as wl
from jaxdepth.data.scannet import select_sources
from jaxdepth.data.synthetic.street import _Looks

if TYPE_CHECKING:
    import trimesh

FOCAL = 0.9                    # fx = fy = FOCAL * width (ScanNet's colour camera: ~58 deg hfov)
SLAB = 0.1                     # thickness of the floor / wall / ceiling slabs (m)
MESH_EDGE = 0.1                # maximum edge of the ground-truth mesh triangles (m)
POSTERS = ("coffee", "chelsea", "astronaut", "rocket")
WALL_COLOURS = ((0.85, 0.82, 0.74), (0.74, 0.8, 0.84), (0.86, 0.76, 0.68), (0.78, 0.82, 0.72),
                (0.9, 0.88, 0.84))
WOOD = ((0.55, 0.38, 0.22), (0.68, 0.5, 0.32), (0.42, 0.28, 0.18), (0.75, 0.62, 0.45))
FABRIC = ((0.35, 0.4, 0.55), (0.6, 0.3, 0.28), (0.45, 0.5, 0.4), (0.7, 0.68, 0.6))
ROOM_STYLES = ("plain", "ambiguous")
# Surface ids of the material/ PNGs (0: nothing hit, which a closed room never shows).
MATERIALS = ("none", "floor", "ceiling", "wall_textured", "wall_blank", "furniture_textured",
             "furniture_blank", "poster", "rug") + ambiguous.PIECE_KINDS
MATERIAL_IDS = {name: i for i, name in enumerate(MATERIALS)}
TEXTURELESS_MATERIALS = ("ceiling", "wall_blank", "furniture_blank") + ambiguous.PIECE_KINDS


def intrinsics(width: int, height: int) -> np.ndarray:
    """(3, 3) K of the synthetic camera: square pixels, centre at ((W-1)/2, (H-1)/2)."""
    f = FOCAL * width
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0, 0, 1.0]])


# ----------------------------------------------------------------------------- the room

class _Room:
    """Builder state: the scene builder, looks, and the boxes that make up the surface."""

    def __init__(self, rng, atlas):
        self.rng, self.b = rng, sr.SceneBuilder(atlas)
        self.lk = _Looks(self.b, atlas)
        self.furniture = []                  # (lo, hi) of every furniture box

    def box(self, lo, hi, look, material: str):
        self.b.add_box(lo, hi, MATERIAL_IDS[material], look)
        self.furniture.append((np.asarray(lo, float), np.asarray(hi, float)))

    def tiled(self, texture, tile, colour, contrast, **kw):
        return self.lk.tiled(texture, tile, colour, contrast, self.rng, **kw)


def _wall_spot(rng, size, depth, width, used):
    """A free place along a wall for a piece `width` wide and `depth` deep: returns
    (lo_xy, hi_xy), or None (`walls.wall_slot` on any wall)."""
    slot = wl.wall_slot(rng, size, width, used)
    if slot is None:
        return None
    wall, a = slot
    lo, hi = wl.wall_box(size, wall, a, a + width, 0.0, depth, 0.0, 0.0)
    return tuple(lo[:2]), tuple(hi[:2])


def build_room(rng, atlas: tx.TextureAtlas, room_style: str = "plain"):
    """-> (Scene, room size (3,), furniture boxes [(lo, hi)], pieces [ambiguous.Piece]),
    deterministic from rng. room_style: one of `ROOM_STYLES`; "ambiguous" paints the walls
    and adds `ambiguous.add_pieces` to the plain room (whose boxes end the furniture list);
    "plain" has no pieces."""
    if room_style not in ROOM_STYLES:
        raise ValueError(f"room_style={room_style!r}: expected one of {ROOM_STYLES}")
    size = np.array([rng.uniform(4.2, 5.6), rng.uniform(3.6, 4.6), rng.uniform(2.5, 2.9)])
    L, W, H = size
    room = _Room(rng, atlas)
    b, s = room.b, SLAB
    blank = rng.choice(4, size=int(rng.integers(1, 3)), replace=False)
    slabs = [((0, -s, 0), (L, 0, H)), ((0, W, 0), (L, W + s, H)),
             ((-s, 0, 0), (0, W, H)), ((L, 0, 0), (L + s, W, H))]
    brick = int(rng.integers(4)) if rng.random() < 0.4 else -1    # one feature wall
    blank_walls, wall_colours = {}, []   # textureless walls: wall -> (colour, look)
    for k, (lo, hi) in enumerate(slabs):
        colour = WALL_COLOURS[rng.integers(len(WALL_COLOURS))]
        # Textureless: the ambiguous case for photometric depth. The ambiguous style paints
        # the wallpapered walls too (the same number of draws: the plain room's stay).
        material = "wall_textured"
        if k in blank or (room_style == "ambiguous" and k != brick):
            look = room.tiled("noise_smooth", 12.0, colour, 0.03)
            blank_walls[k] = (colour, look)
            material = "wall_blank"
        elif k == brick:
            colour = (0.6, 0.42, 0.33) if rng.random() < 0.5 else (0.7, 0.66, 0.6)
            look = room.tiled("brick", 1.6, colour, 0.8)
        else:
            look = room.tiled("noise_fine", 1.6, colour, 0.5, detail=atlas.index("noise_mid"),
                              detail_tile=3.0, detail_gain=0.4)
        b.add_box(lo, hi, MATERIAL_IDS[material], look)
        wall_colours.append(colour)
    floor = room.tiled("noise_mid", (1.8, 0.25), WOOD[rng.integers(len(WOOD))], 0.7,
                       detail=atlas.index("noise_fine"), detail_tile=0.8, detail_gain=0.3)
    b.add_box((-s, -s, -s), (L + s, W + s, 0), MATERIAL_IDS["floor"], floor)
    b.add_box((-s, -s, H), (L + s, W + s, H + s), MATERIAL_IDS["ceiling"],
              room.tiled("noise_smooth", 10.0, (0.93, 0.93, 0.91), 0.02))
    used = {k: [] for k in range(4)}

    def along_wall(depth, width):
        return _wall_spot(rng, size, depth, width, used)

    spot = along_wall(rng.uniform(0.8, 0.95), rng.uniform(1.6, 2.1))       # bed / sofa
    if spot:
        (x0, y0), (x1, y1) = spot
        room.box((x0, y0, 0), (x1, y1, rng.uniform(0.4, 0.55)),
                 room.tiled("noise_fine", 0.6, FABRIC[rng.integers(len(FABRIC))], 0.6),
                 "furniture_textured")
    spot = along_wall(0.55, rng.uniform(0.8, 1.3))                          # wardrobe
    if spot:
        (x0, y0), (x1, y1) = spot
        plain = rng.random() < 0.5
        look = (room.tiled("noise_smooth", 8.0, (0.86, 0.85, 0.8), 0.03) if plain else
                room.tiled("noise_mid", (1.5, 0.3), WOOD[rng.integers(len(WOOD))], 0.8))
        room.box((x0, y0, 0), (x1, y1, rng.uniform(1.7, 2.1)), look,
                 "furniture_blank" if plain else "furniture_textured")
    spot = along_wall(0.7, rng.uniform(1.1, 1.5))                           # desk + chair
    if spot:
        (x0, y0), (x1, y1) = spot
        wood = room.tiled("noise_mid", (1.2, 0.2), WOOD[rng.integers(len(WOOD))], 0.8)
        top = rng.uniform(0.72, 0.78)
        room.box((x0, y0, top - 0.04), (x1, y1, top), wood, "furniture_textured")
        for lx, ly in ((x0, y0), (x1 - 0.05, y0), (x0, y1 - 0.05), (x1 - 0.05, y1 - 0.05)):
            room.box((lx, ly, 0), (lx + 0.05, ly + 0.05, top - 0.04), wood,
                     "furniture_textured")
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        centre = 0.5 * size[:2]
        # The chair stands on the room side of the desk.
        dx, dy = np.sign(centre[0] - cx) * (x1 - x0 < y1 - y0), np.sign(centre[1] - cy) * (
            x1 - x0 >= y1 - y0)
        px, py = cx + dx * 0.5 * (x1 - x0 + 0.3), cy + dy * 0.5 * (y1 - y0 + 0.3)
        seat = room.tiled("noise_fine", 0.5, FABRIC[rng.integers(len(FABRIC))], 0.5)
        room.box((px - 0.22, py - 0.22, 0), (px + 0.22, py + 0.22, 0.46), seat,
                 "furniture_textured")
    spot = along_wall(0.35, rng.uniform(0.7, 1.1))                          # shelf
    if spot:
        (x0, y0), (x1, y1) = spot
        room.box((x0, y0, 0), (x1, y1, rng.uniform(0.8, 1.3)),
                 room.tiled("gravel", 0.5, WOOD[rng.integers(len(WOOD))], 0.7),
                 "furniture_textured")
    for name in rng.choice(POSTERS, size=2, replace=False):                 # posters
        w, h = rng.uniform(0.5, 0.9), rng.uniform(0.4, 0.7)
        spot = along_wall(0.015, w)
        if spot:
            (x0, y0), (x1, y1) = spot
            z0 = rng.uniform(1.2, 1.6)
            room.box((x0, y0, z0), (x1, y1, z0 + h), room.lk.photo(str(name), w, h), "poster")
    rx, ry = rng.uniform(1.4, 2.2), rng.uniform(1.0, 1.6)                    # rug
    c = 0.5 * size[:2] + rng.uniform(-0.3, 0.3, 2)
    room.box((c[0] - rx / 2, c[1] - ry / 2, 0), (c[0] + rx / 2, c[1] + ry / 2, 0.012),
             room.tiled("grass", 0.5, FABRIC[rng.integers(len(FABRIC))], 0.6), "rug")
    pieces = []
    if room_style == "ambiguous":
        # A child generator: the plain room's draws, and the camera's after them, stay
        # those of the plain room of the same seed.
        pieces = ambiguous.add_pieces(room, rng.spawn(1)[0], size, blank_walls, wall_colours,
                                      used)
    return b.build(), size, room.furniture, pieces


# ----------------------------------------------------------------------------- the camera

def look_pose(position, yaw, pitch, roll) -> np.ndarray:
    """(4, 4) camera-to-world of a camera at `position` looking along yaw (about world z,
    from x) and pitch (up positive), rolled about its optical axis; x right, y down, z
    forward."""
    f = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    c, s = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, f], 1) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T[:3, 3] = position
    return T


def _sines(rng, t, amplitude, period_lo, period_hi, count=2):
    out = np.zeros_like(t)
    for _ in range(count):
        out += amplitude * np.sin(2 * np.pi * t / rng.uniform(period_lo, period_hi)
                                  + rng.uniform(0, 2 * np.pi))
    return out


def _clear_of(xy, furniture, margin):
    """Every position (N, 2) keeps `margin` metres horizontally from every box above the
    floor covering (rugs and the like, under 5 cm, can be walked over)."""
    for lo, hi in furniture:
        if hi[2] < 0.05:
            continue
        dx = np.maximum(np.maximum(lo[0] - xy[:, 0], xy[:, 0] - hi[0]), 0.0)
        dy = np.maximum(np.maximum(lo[1] - xy[:, 1], xy[:, 1] - hi[1]), 0.0)
        if np.any(np.hypot(dx, dy) < margin):
            return False
    return True


def camera_trajectory(rng, size, furniture, num_frames: int) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses of a smooth hand-held sweep through the room.

    Drift 1.2-1.6 cm per frame along a random heading with slow sideways sway (their sum
    stays within 1-2 cm per frame), a yaw turn of 0.35-0.6 degrees per frame, pitch -12 to
    -24 degrees with a slow nod, small roll, and 2 mm / 0.15 degree shake. Redrawn until the
    camera stays 0.8 m from the walls and 0.45 m from the furniture and every target but
    the first (and those in the last 10 frames) has sources under the VDN rule."""
    t = np.arange(num_frames, dtype=np.float64)
    L, W = size[:2]
    for _ in range(200):
        speed = rng.uniform(0.012, 0.016)
        heading = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(heading), np.sin(heading)])
        n = np.array([-d[1], d[0]])
        centre = 0.5 * size[:2] + rng.uniform(-0.3, 0.3, 2)
        along = speed * (t - 0.5 * (num_frames - 1))
        # Sway of period P and amplitude a has speed 2 pi a / P = 0.3 speed at most, so the
        # camera never slows to a halt (sources would then lie too far away in time).
        period = rng.uniform(70.0, 120.0)
        sway = 0.3 * speed * period / (2 * np.pi) * np.sin(2 * np.pi * t / period
                                                             + rng.uniform(0, 2 * np.pi))
        xy = centre + along[:, None] * d + sway[:, None] * n
        xy += np.stack([_sines(rng, t, 0.001, 8, 14), _sines(rng, t, 0.001, 8, 14)], 1)
        if (xy.min(0) < 0.8).any() or xy[:, 0].max() > L - 0.8 or xy[:, 1].max() > W - 0.8:
            continue
        if not _clear_of(xy, furniture, 0.45):
            continue
        z = rng.uniform(1.3, 1.6) + _sines(rng, t, 0.015, 50, 90, 1) + _sines(rng, t, 0.001,
                                                                              7, 12)
        rate = np.radians(rng.uniform(0.35, 0.6)) * rng.choice([-1.0, 1.0])
        yaw = rng.uniform(0, 2 * np.pi) + rate * t + _sines(rng, t, np.radians(2.0), 70, 110, 1)
        pitch = -np.radians(rng.uniform(12.0, 24.0)) + _sines(rng, t, np.radians(3.0), 60, 100,
                                                             1)
        roll = _sines(rng, t, np.radians(1.0), 50, 90, 1)
        shake = [_sines(rng, t, np.radians(0.08), 6, 11) for _ in range(3)]
        poses = np.stack([look_pose((x, y, h), a + s0, p + s1, r + s2) for x, y, h, a, p, r,
                          s0, s1, s2 in zip(xy[:, 0], xy[:, 1], z, yaw, pitch, roll, *shake)])
        triples, _ = select_sources(poses, np.ones(num_frames, bool))
        # Frame 0 has nothing before it; a target within 10 frames of the end may lack
        # frames after it. Every other target must find both sources.
        if set(range(10, num_frames - 10, 10)) <= set(triples[:, 0].tolist()):
            return poses
    raise RuntimeError("camera_trajectory: no admissible trajectory in 200 draws (room too "
                       "small for the number of frames?)")


# ----------------------------------------------------------------------------- the mesh

def room_surface(size, furniture, max_edge: float = MESH_EDGE) -> trimesh.Trimesh:
    """The analytic surface: the room interior box and every furniture box, triangulated
    with edges <= max_edge (uniform vertex density, which recall, a vertex count, needs)."""
    # trimesh (with scipy.spatial and networkx, ~1 s) only when a room's mesh is built: the
    # training and evaluation commands import this module but write no mesh
    import trimesh

    parts = [trimesh.creation.box(bounds=np.array([[0, 0, 0], size]))]
    parts += [trimesh.creation.box(bounds=np.stack([lo, hi])) for lo, hi in furniture]
    mesh = trimesh.util.concatenate(parts)
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
    return trimesh.Trimesh(v, f, process=False)


def observed_faces(points, depths, poses, K, tolerance=0.01) -> np.ndarray:
    """points (P, 3) world -> (P,) bool: some frame sees the point, i.e. it projects inside
    the image in front of the camera and its z is within tolerance + 0.5 % of the rendered
    depth at the nearest pixel (an occluded point lies behind that depth)."""
    seen = np.zeros(len(points), bool)
    h, w = depths.shape[1:]
    for depth, pose in zip(depths, poses):
        inv = np.linalg.inv(pose)
        cam = points @ inv[:3, :3].T + inv[:3, 3]
        z = cam[:, 2]
        front = z > 1e-3
        zs = np.where(front, z, 1.0)     # projection divides by z
        u = np.floor(K[0, 0] * cam[:, 0] / zs + K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(K[1, 1] * cam[:, 1] / zs + K[1, 2] + 0.5).astype(np.int64)
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = depth[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)]
        seen |= inside & (np.abs(d - z) < tolerance + 0.005 * z)
    return seen


def observed_mesh(size, furniture, depths, poses, K) -> trimesh.Trimesh:
    """`room_surface` restricted to the triangles whose centroid some frame sees."""
    mesh = room_surface(size, furniture)
    keep = observed_faces(mesh.triangles_center, depths, poses, K)
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    return mesh


# ----------------------------------------------------------------------------- files

def _write_matrix(path, M):
    kf.write_text(path, "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in M))


def _write_depth_mm(path, depth):
    """uint16 PNG in millimetres, 0 = unknown (also beyond the 65.535 m the format holds)."""
    q = np.round(np.asarray(depth, np.float64) * 1000.0)
    q = np.where((depth > 0) & (q <= 65535), q, 0).astype(np.uint16)
    if not cv2.imwrite(path, q):
        raise OSError(f"cannot write {path}")


def scene_name(index: int) -> str:
    return f"scene{index:04d}_00"


def write_scene(out_dir: str, index: int, *, num_frames: int = 120, width: int = 384,
                height: int = 256, seed: int = 0, room_style: str = "plain", bar=None) -> dict:
    """Render and write scene `index` of dataset `seed` in `room_style` (`ROOM_STYLES`);
    returns its name, path, poses, K, mesh size and render time."""
    rng = np.random.default_rng([seed, index, 7])
    scene, size, furniture, _ = build_room(rng, tx.default_atlas(), room_style)
    poses = camera_trajectory(rng, size, furniture, num_frames)
    K = intrinsics(width, height)
    name = scene_name(index)
    root = os.path.join(out_dir, name)
    kf.makedirs(*(os.path.join(root, d) for d in ("color", "depth", "pose", "intrinsic",
                                                  "material")))
    M = np.eye(4)
    M[:3, :3] = K
    for which in ("color", "depth"):
        _write_matrix(os.path.join(root, "intrinsic", f"intrinsic_{which}.txt"), M)
        _write_matrix(os.path.join(root, "intrinsic", f"extrinsic_{which}.txt"), np.eye(4))
    depths = np.empty((num_frames, height, width), np.float32)
    t_render = 0.0
    for i, pose in enumerate(poses):
        t0 = _time.perf_counter()
        out = sr.render(scene, pose, K, width, height)
        t_render += _time.perf_counter() - t0
        depths[i] = out["depth"]
        bgr = np.round(np.clip(out["image"], 0, 1) * 255).astype(np.uint8)[..., ::-1]
        if not cv2.imwrite(os.path.join(root, "color", f"{i}.jpg"), np.ascontiguousarray(bgr),
                           [cv2.IMWRITE_JPEG_QUALITY, 95]):
            raise OSError(f"cannot write {root}/color/{i}.jpg")
        _write_depth_mm(os.path.join(root, "depth", f"{i}.png"), out["depth"])
        kf.write_uint8_png(os.path.join(root, "material", f"{i}.png"), out["material"])
        _write_matrix(os.path.join(root, "pose", f"{i}.txt"), pose)
        if bar is not None:
            bar.update(1)
    mesh = observed_mesh(size, furniture, depths, poses, K)
    mesh.export(os.path.join(root, f"{name}_vh_clean_2.ply"))
    return dict(name=name, path=root, poses=poses, K=K, size=size, faces=len(mesh.faces),
                render_seconds=t_render)


def manifest_settings(num_sequences: int, frames: int, width: int, height: int,
                      val_sequences: int, seed: int, room_style: str = "plain") -> dict:
    """What a folder's manifest (`driving.write_manifest`, kind "indoor") records of indoor
    data: bin/make_synthetic.py's flag names; room_style only when not plain, so the
    manifests of plain rooms keep the bytes they had before the styles."""
    settings = {"num_sequences": num_sequences, "frames": frames, "width": width,
                "height": height, "val_sequences": val_sequences, "seed": seed}
    if room_style != "plain":
        settings["room_style"] = room_style
    return settings


def write_indoor_dataset(out_dir: str, *, num_scenes: int = 6, frames_per_scene: int = 120,
                         width: int = 384, height: int = 256, seed: int = 0,
                         val_scenes: int = 2, room_style: str = "plain",
                         progress: bool = True) -> dict:
    """Write `num_scenes` rooms in the ScanNet export layout plus scene lists (the last
    `val_scenes` scenes are val, the others train). room_style: "plain" (the default) or
    "ambiguous" (module docstring, "Room styles"). Same arguments -> identical files.
    Returns a summary: out_dir, scenes (per scene: name, path, poses, K, size, faces),
    splits {train, val: path}, frames, seconds_per_frame."""
    if room_style not in ROOM_STYLES:
        raise ValueError(f"room_style={room_style!r}: expected one of {ROOM_STYLES}")
    if not 0 < val_scenes < num_scenes:
        raise ValueError(f"val_scenes={val_scenes} must be in [1, num_scenes={num_scenes})")
    if frames_per_scene < 21:
        raise ValueError(f"frames_per_scene={frames_per_scene}: need >= 21 (a target at "
                         "frame 10 or 20 with sources on both sides)")
    kf.makedirs(os.path.join(out_dir, "splits"))
    bar = tqdm.tqdm(total=num_scenes * frames_per_scene, disable=not progress,
                    desc="synthetic indoor", unit="frame")
    scenes = [write_scene(out_dir, k, num_frames=frames_per_scene, width=width, height=height,
                          seed=seed, room_style=room_style, bar=bar) for k in range(num_scenes)]
    bar.close()
    n_train = num_scenes - val_scenes
    splits = {}
    for split, chosen in (("train", scenes[:n_train]), ("val", scenes[n_train:])):
        splits[split] = os.path.join(out_dir, "splits", f"scannetv2_{split}.txt")
        kf.write_text(splits[split], "".join(s["name"] + "\n" for s in chosen))
    frames = num_scenes * frames_per_scene
    return dict(out_dir=out_dir, scenes=scenes, splits=splits, frames=frames, width=width,
                height=height,
                seconds_per_frame=sum(s["render_seconds"] for s in scenes) / frames)
