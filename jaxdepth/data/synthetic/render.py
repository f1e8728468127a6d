"""Exact ray casting of analytic primitives in numpy: the renderer behind the synthetic scenes.

A `Scene` is a flat table of primitives (boxes, vertical cylinders, infinite planes) attached to
rigid objects (object 0 is the static world; others move with constant velocity), plus a
texture atlas and a table of "looks" (texture, metric tile size, colour, procedural pattern).
Everything is in metres: textures are mapped by surface coordinates in metres, so their scale
is consistent with depth. Boxes are hit from outside *or inside* (first positive crossing), so
a room is a box seen from within and the same caster serves indoor layouts.

Two ray grids share one caster: `pinhole_rays` (an image; ray z-component 1 in the camera frame,
so the ray parameter *is* the camera z-depth) and `spherical_rays` (a spinning LiDAR; unit
directions, so the parameter is the range). Each primitive is only tested against the
rectangle of the grid its bounds can reach, which keeps a 640x192 frame well under a second.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxdepth.data.synthetic import textures as tx

BOX, CYLINDER = 0, 1
_EPS = 1e-6        # minimum ray parameter: a hit at the ray origin is no hit
_NEAR = 1e-3       # near plane (m) used to clip primitive bounds behind a pinhole camera
_BOX_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                       (0, 4), (1, 5), (2, 6), (3, 7)])


@dataclasses.dataclass(frozen=True)
class Scene:
    """Flat primitive table. P primitives, O objects, Q planes, L looks.

    prim_kind (P,) BOX | CYLINDER; prim_obj, prim_mat, prim_look (P,) int;
    prim_a, prim_b (P, 3): box lo / hi corners, or cylinder (cx, cy, z0) / (radius, z1, 0), in
    the object's frame; prim_corners (P, 8, 3) local bounding-box corners.
    obj_pos (O, 3) position at time 0, obj_vel (O, 3) m/s, obj_rot (O, 3, 3) object-to-world.
    plane_n (Q, 3) unit normal, plane_d (Q,) offset (n.x = d), plane_u / plane_v (Q, 3)
    texture axes, plane_mat / plane_look (Q,). Plane hits get ids P + q.
    """

    prim_kind: np.ndarray
    prim_obj: np.ndarray
    prim_mat: np.ndarray
    prim_look: np.ndarray
    prim_a: np.ndarray
    prim_b: np.ndarray
    prim_corners: np.ndarray
    obj_pos: np.ndarray
    obj_vel: np.ndarray
    obj_rot: np.ndarray
    plane_n: np.ndarray
    plane_d: np.ndarray
    plane_u: np.ndarray
    plane_v: np.ndarray
    plane_mat: np.ndarray
    plane_look: np.ndarray
    looks: tuple
    look_table: dict
    atlas: tx.TextureAtlas
    sky_zenith: tuple = (0.38, 0.55, 0.85)
    sky_horizon: tuple = (0.78, 0.84, 0.92)
    sky_clouds: int = -1
    sun: tuple = (-0.35, 0.45, 0.82)

    @property
    def num_prims(self) -> int:
        return len(self.prim_kind)

    def object_pose(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(O, 3, 3) rotations and (O, 3) positions of every object at `time` seconds."""
        return self.obj_rot, self.obj_pos + self.obj_vel * float(time)


class SceneBuilder:
    """Accumulates primitives; `build()` freezes them into a `Scene`."""

    def __init__(self, atlas: tx.TextureAtlas):
        self.atlas = atlas
        self._prims, self._planes, self._looks = [], [], []
        self._objs = [(np.zeros(3), np.zeros(3), np.eye(3))]
        self._sky = {}

    def set_sky(self, *, zenith=None, horizon=None, clouds: int = -1, sun=None) -> None:
        """Sky colours, an optional cloud texture id, and the sun direction (world)."""
        kw = dict(sky_zenith=zenith, sky_horizon=horizon, sky_clouds=clouds, sun=sun)
        self._sky = {k: tuple(v) if isinstance(v, (list, np.ndarray)) else v
                     for k, v in kw.items() if v is not None}

    def add_look(self, look: tx.Look) -> int:
        self._looks.append(look)
        return len(self._looks) - 1

    def add_object(self, position, yaw: float = 0.0, velocity=(0.0, 0.0, 0.0)) -> int:
        """A rigid object rotated by `yaw` about z, at `position` + `velocity` * t."""
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._objs.append((np.asarray(position, float), np.asarray(velocity, float), rot))
        return len(self._objs) - 1

    def add_box(self, lo, hi, material: int, look: int, obj: int = 0) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if np.any(hi <= lo):
            raise ValueError(f"add_box: hi {hi} must exceed lo {lo} on every axis")
        self._prims.append((BOX, obj, material, look, lo, hi, lo, hi))

    def add_cylinder(self, centre_xy, radius: float, z0: float, z1: float, material: int,
                     look: int, obj: int = 0) -> None:
        """A vertical (z-axis) cylinder with caps."""
        if radius <= 0 or z1 <= z0:
            raise ValueError(f"add_cylinder: need radius > 0 and z1 > z0, got {radius}, {z0}, {z1}")
        cx, cy = map(float, centre_xy)
        a, b = np.array([cx, cy, z0]), np.array([radius, z1, 0.0])
        lo, hi = np.array([cx - radius, cy - radius, z0]), np.array([cx + radius, cy + radius, z1])
        self._prims.append((CYLINDER, obj, material, look, a, b, lo, hi))

    def add_plane(self, normal, offset: float, material: int, look: int, u_axis, v_axis) -> None:
        n = np.asarray(normal, float)
        self._planes.append((n / np.linalg.norm(n), float(offset), np.asarray(u_axis, float),
                             np.asarray(v_axis, float), material, look))

    def build(self) -> Scene:
        p = self._prims
        lo = np.array([q[6] for q in p]).reshape(-1, 3)
        hi = np.array([q[7] for q in p]).reshape(-1, 3)
        bits = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], bool)
        corners = np.where(bits[None], hi[:, None], lo[:, None])
        pl = self._planes
        return Scene(
            prim_kind=np.array([q[0] for q in p], np.int8),
            prim_obj=np.array([q[1] for q in p], np.int64),
            prim_mat=np.array([q[2] for q in p], np.int64),
            prim_look=np.array([q[3] for q in p], np.int64),
            prim_a=np.array([q[4] for q in p]).reshape(-1, 3),
            prim_b=np.array([q[5] for q in p]).reshape(-1, 3),
            prim_corners=corners,
            obj_pos=np.array([o[0] for o in self._objs]),
            obj_vel=np.array([o[1] for o in self._objs]),
            obj_rot=np.array([o[2] for o in self._objs]),
            plane_n=np.array([q[0] for q in pl]).reshape(-1, 3),
            plane_d=np.array([q[1] for q in pl]),
            plane_u=np.array([q[2] for q in pl]).reshape(-1, 3),
            plane_v=np.array([q[3] for q in pl]).reshape(-1, 3),
            plane_mat=np.array([q[4] for q in pl], np.int64),
            plane_look=np.array([q[5] for q in pl], np.int64),
            looks=tuple(self._looks), look_table=tx.look_table(self._looks), atlas=self.atlas,
            **self._sky)


@dataclasses.dataclass
class RayGrid:
    """Rays from one origin on a (rows, cols) grid; `rects` maps world-space corner sets to
    the index rectangles of rays that can reach them."""

    origin: np.ndarray           # (3,) world
    dirs: np.ndarray             # (R, C, 3) world directions (not necessarily unit)
    world_to_sensor: np.ndarray  # (4, 4)
    kind: str                    # "pinhole" | "spherical"
    K: np.ndarray = None         # pinhole (3, 3)
    elevations: np.ndarray = None  # spherical (R,) radians, strictly decreasing
    azimuth_step: float = 0.0      # spherical, radians; column j looks at azimuth j * step

    def __post_init__(self):
        d = self.dirs
        # Guards the slab test: 1/0 would give inf * 0 = nan where a ray lies in a face plane.
        safe = np.where(np.abs(d) < 1e-12, np.where(d < 0, -1e-12, 1e-12), d)
        self.inv = [np.ascontiguousarray(1.0 / safe[..., k]) for k in range(3)]
        self.comp = [np.ascontiguousarray(d[..., k]) for k in range(3)]

    def rects(self, corners: np.ndarray) -> list:
        """corners: (P, 8, 3) world -> per primitive a list of (r0, r1, c0, c1) rectangles."""
        r, t = self.world_to_sensor[:3, :3], self.world_to_sensor[:3, 3]
        local = corners @ r.T + t
        return self._pinhole_rects(local) if self.kind == "pinhole" else self._sphere_rects(local)

    def _pinhole_rects(self, pc):
        rows, cols = self.dirs.shape[:2]
        z = pc[..., 2]
        a, b = pc[:, _BOX_EDGES[:, 0]], pc[:, _BOX_EDGES[:, 1]]
        za, zb = a[..., 2], b[..., 2]
        cross = (za > _NEAR) != (zb > _NEAR)
        s = np.where(cross, (_NEAR - za) / np.where(cross, zb - za, 1.0), 0.0)
        pts = np.concatenate([pc, a + s[..., None] * (b - a)], 1)          # (P, 20, 3)
        ok = np.concatenate([z > _NEAR, cross], 1)
        zz = np.maximum(pts[..., 2], _NEAR)
        k = self.K
        u = np.clip(k[0, 0] * pts[..., 0] / zz + k[0, 2], -2.0, cols + 2.0)
        v = np.clip(k[1, 1] * pts[..., 1] / zz + k[1, 2], -2.0, rows + 2.0)
        big = np.inf
        u0 = np.where(ok, u, big).min(1); u1 = np.where(ok, u, -big).max(1)
        v0 = np.where(ok, v, big).min(1); v1 = np.where(ok, v, -big).max(1)
        out = []
        for i in range(len(pc)):
            if not ok[i].any():
                out.append([])
                continue
            c0, c1 = max(int(np.floor(u0[i])), 0), min(int(np.ceil(u1[i])) + 1, cols)
            r0, r1 = max(int(np.floor(v0[i])), 0), min(int(np.ceil(v1[i])) + 1, rows)
            out.append([(r0, r1, c0, c1)] if (r1 > r0 and c1 > c0) else [])
        return out

    def _sphere_rects(self, pc):
        rows, cols = self.dirs.shape[:2]
        lo, hi = pc.min(1), pc.max(1)
        dxm = np.maximum(np.maximum(lo[:, 0], -hi[:, 0]), 0.0)
        dym = np.maximum(np.maximum(lo[:, 1], -hi[:, 1]), 0.0)
        dmin = np.hypot(dxm, dym)
        cx = np.stack([lo[:, 0], hi[:, 0], lo[:, 0], hi[:, 0]], 1)
        cy = np.stack([lo[:, 1], lo[:, 1], hi[:, 1], hi[:, 1]], 1)
        dmax = np.hypot(cx, cy).max(1)
        # Exact elevation bounds of an axis-aligned box seen from the origin.
        e_hi = np.arctan2(hi[:, 2], np.where(hi[:, 2] > 0, dmin, dmax))
        e_lo = np.arctan2(lo[:, 2], np.where(lo[:, 2] < 0, dmin, dmax))
        az_c = np.arctan2(0.5 * (lo[:, 1] + hi[:, 1]), 0.5 * (lo[:, 0] + hi[:, 0]))
        rel = np.angle(np.exp(1j * (np.arctan2(cy, cx) - az_c[:, None])))
        inside = dmin <= 0.0
        el = -self.elevations                       # increasing
        step = self.azimuth_step
        out = []
        for i in range(len(pc)):
            r0 = max(int(np.searchsorted(el, -e_hi[i], "left")) - 1, 0)
            r1 = min(int(np.searchsorted(el, -e_lo[i], "right")) + 1, rows)
            if r1 <= r0:
                out.append([])
                continue
            if inside[i]:
                out.append([(r0, r1, 0, cols)])
                continue
            j0 = int(np.floor((az_c[i] + rel[i].min()) / step)) - 1
            j1 = int(np.ceil((az_c[i] + rel[i].max()) / step)) + 2
            if j1 - j0 >= cols:
                out.append([(r0, r1, 0, cols)])
                continue
            j0m = j0 % cols
            j1m = j0m + (j1 - j0)
            if j1m <= cols:
                out.append([(r0, r1, j0m, j1m)])
            else:
                out.append([(r0, r1, j0m, cols), (r0, r1, 0, j1m - cols)])
        return out


def pinhole_rays(cam_to_world: np.ndarray, K: np.ndarray, width: int, height: int) -> RayGrid:
    """Rays through pixel centres at integer (u, v); direction = R @ K^-1 [u, v, 1]."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xn = (u - K[0, 2]) / K[0, 0]
    yn = (v - K[1, 2]) / K[1, 1]
    cam = np.stack([xn, yn, np.ones_like(xn)], -1)
    rot = cam_to_world[:3, :3]
    return RayGrid(origin=cam_to_world[:3, 3].copy(), dirs=cam @ rot.T,
                   world_to_sensor=np.linalg.inv(cam_to_world), kind="pinhole", K=np.array(K))


def spherical_rays(sensor_to_world: np.ndarray, elevations_deg, azimuth_step_deg: float) -> RayGrid:
    """LiDAR rays: rows = elevations (decreasing), columns = azimuth j * step from the sensor x
    axis towards y (counter-clockwise seen from above). Unit directions."""
    el = np.deg2rad(np.asarray(elevations_deg, np.float64))
    if np.any(np.diff(el) >= 0):
        raise ValueError("spherical_rays: elevations_deg must be strictly decreasing")
    cols = int(round(360.0 / azimuth_step_deg))
    az = np.arange(cols) * np.deg2rad(azimuth_step_deg)
    e, a = np.meshgrid(el, az, indexing="ij")
    local = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)
    rot = sensor_to_world[:3, :3]
    return RayGrid(origin=sensor_to_world[:3, 3].copy(), dirs=local @ rot.T,
                   world_to_sensor=np.linalg.inv(sensor_to_world), kind="spherical",
                   elevations=el, azimuth_step=np.deg2rad(azimuth_step_deg))


def _box_t(o, dc, inv, lo, hi):
    """Slab test of one box; o (3,) origin, dc / inv lists of 3 (h, w) direction components
    and their inverses. Returns the first positive crossing (entry from outside, exit from
    inside), inf where missed."""
    t1 = (lo[0] - o[0]) * inv[0]; t2 = (hi[0] - o[0]) * inv[0]
    tn = np.minimum(t1, t2); tf = np.maximum(t1, t2)
    for k in (1, 2):
        t1 = (lo[k] - o[k]) * inv[k]; t2 = (hi[k] - o[k]) * inv[k]
        np.maximum(tn, np.minimum(t1, t2), out=tn)
        np.minimum(tf, np.maximum(t1, t2), out=tf)
    t = np.where(tn > _EPS, tn, tf)
    t[(tf < tn) | (tf <= _EPS)] = np.inf
    return t


def _cylinder_t(o, dc, inv, a, b):
    """First positive crossing of a capped vertical cylinder (cx, cy, z0), (r, z1, -)."""
    px, py = o[0] - a[0], o[1] - a[1]
    r, z0, z1 = b[0], a[2], b[1]
    dx, dy, dz = dc
    qa = dx * dx + dy * dy
    qb = px * dx + py * dy
    qc = px * px + py * py - r * r
    disc = qb * qb - qa * qc
    # Guards vertical rays (qa = 0): they can only hit the caps.
    qa_safe = np.maximum(qa, 1e-18)
    sq = np.sqrt(np.maximum(disc, 0.0))
    te, tx_ = (-qb - sq) / qa_safe, (-qb + sq) / qa_safe
    ts = np.where(te > _EPS, te, tx_)
    zs = o[2] + ts * dz
    ts = np.where((disc >= 0) & (qa > 1e-18) & (ts > _EPS) & (zs >= z0) & (zs <= z1), ts, np.inf)
    for zc in (z0, z1):
        tc = (zc - o[2]) * inv[2]
        ex, ey = px + tc * dx, py + tc * dy
        ok = (tc > _EPS) & (ex * ex + ey * ey <= r * r)
        ts = np.where(ok & (tc < ts), tc, ts)
    return ts


def cast(scene: Scene, rays: RayGrid, time: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit per ray. Returns t (R, C) float64 ray parameter (inf: no hit) and
    prim (R, C) int64 primitive id (planes: num_prims + q; -1: no hit)."""
    shape = rays.dirs.shape[:2]
    t_best = np.full(shape, np.inf)
    prim = np.full(shape, -1, np.int64)
    o = rays.origin
    for q in range(len(scene.plane_d)):
        n = scene.plane_n[q]
        den = n[0] * rays.comp[0] + n[1] * rays.comp[1] + n[2] * rays.comp[2]
        with np.errstate(divide="ignore"):
            t = (scene.plane_d[q] - n @ o) / den
        better = (t > _EPS) & (t < t_best)
        t_best[better] = t[better]
        prim[better] = scene.num_prims + q
    if scene.num_prims == 0:
        return t_best, prim
    rot, pos = scene.object_pose(time)
    ob = scene.prim_obj
    corners = np.einsum("pij,pkj->pki", rot[ob], scene.prim_corners) + pos[ob][:, None]
    for p, rect_list in enumerate(rays.rects(corners)):
        j = ob[p]
        moving = j != 0
        if moving:
            ol = rot[j].T @ (o - pos[j])
        for (r0, r1, c0, c1) in rect_list:
            sl = (slice(r0, r1), slice(c0, c1))
            if moving:
                d3 = np.stack([c[sl] for c in rays.comp], -1) @ rot[j]
                dc = [d3[..., k] for k in range(3)]
                inv = [1.0 / np.where(np.abs(c) < 1e-12, 1e-12, c) for c in dc]
            else:
                ol, dc, inv = o, [c[sl] for c in rays.comp], [c[sl] for c in rays.inv]
            if scene.prim_kind[p] == BOX:
                t = _box_t(ol, dc, inv, scene.prim_a[p], scene.prim_b[p])
            else:
                t = _cylinder_t(ol, dc, inv, scene.prim_a[p], scene.prim_b[p])
            tb, pb = t_best[sl], prim[sl]
            better = t < tb
            tb[better] = t[better]
            pb[better] = p
    return t_best, prim


def surface(scene: Scene, rays: RayGrid, t: np.ndarray, prim: np.ndarray, time: float) -> dict:
    """Attributes of the hits where prim >= 0 (n of them, flattened row-major):
    point (n, 3) world, normal (n, 3) world facing the ray, u, v (n,) metres on the surface,
    material, look (n,) int, index (n,) flat ray index."""
    index = np.flatnonzero(prim.ravel() >= 0)
    pid = prim.ravel()[index]
    tt = t.ravel()[index]
    d = rays.dirs.reshape(-1, 3)[index]
    pw = rays.origin + tt[:, None] * d
    n = np.zeros_like(pw)
    u = np.zeros(len(pid)); v = np.zeros(len(pid))
    mat = np.zeros(len(pid), np.int64); look = np.zeros(len(pid), np.int64)
    is_plane = pid >= scene.num_prims
    if is_plane.any():
        q = pid[is_plane] - scene.num_prims
        n[is_plane] = scene.plane_n[q]
        u[is_plane] = np.einsum("ni,ni->n", pw[is_plane], scene.plane_u[q])
        v[is_plane] = np.einsum("ni,ni->n", pw[is_plane], scene.plane_v[q])
        mat[is_plane] = scene.plane_mat[q]; look[is_plane] = scene.plane_look[q]
    sel = np.flatnonzero(~is_plane)
    if len(sel):
        p = pid[sel]
        obj = scene.prim_obj[p]
        pl = pw[sel]
        rot, pos = scene.object_pose(time)
        mov = np.flatnonzero(obj != 0)          # object 0 (static world) is the identity
        if len(mov):
            pl = pl.copy()
            pl[mov] = np.einsum("nji,nj->ni", rot[obj[mov]], pl[mov] - pos[obj[mov]])
        a, b = scene.prim_a[p], scene.prim_b[p]
        nl, uu, vv = _box_coords(pl, a, b)
        cyl = scene.prim_kind[p] == CYLINDER
        if cyl.any():
            nl[cyl], uu[cyl], vv[cyl] = _cylinder_coords(pl[cyl], a[cyl], b[cyl])
        if len(mov):
            nl[mov] = np.einsum("nij,nj->ni", rot[obj[mov]], nl[mov])
        n[sel] = nl
        u[sel], v[sel] = uu, vv
        mat[sel] = scene.prim_mat[p]; look[sel] = scene.prim_look[p]
    flip = np.einsum("ni,ni->n", n, d) > 0
    n[flip] *= -1.0
    return dict(point=pw, normal=n, u=u, v=v, material=mat, look=look, index=index, t=tt,
                dirs=d)


def _box_coords(pl, lo, hi):
    """Face normal and face coordinates (metres from the face's lower / left edge as seen
    from outside; v is height on vertical faces)."""
    dist = np.abs(np.concatenate([pl - lo, pl - hi], 1))            # (n, 6)
    face = np.argmin(dist, 1)
    axis, sign = face % 3, np.where(face >= 3, 1.0, -1.0)
    nl = np.zeros_like(pl)
    nl[np.arange(len(pl)), axis] = sign
    x, y, z = pl[:, 0], pl[:, 1], pl[:, 2]
    # Vertical faces: u runs to the viewer's right (z x n), so photos are not mirrored.
    u = np.select([axis == 0, axis == 1],
                  [np.where(sign > 0, y - lo[:, 1], hi[:, 1] - y),
                   np.where(sign > 0, hi[:, 0] - x, x - lo[:, 0])], x - lo[:, 0])
    v = np.where(axis == 2, y - lo[:, 1], z - lo[:, 2])
    return nl, u, v


def _cylinder_coords(pl, a, b):
    rx, ry = pl[:, 0] - a[:, 0], pl[:, 1] - a[:, 1]
    rad = np.hypot(rx, ry)
    dz_top, dz_bot = np.abs(pl[:, 2] - b[:, 1]), np.abs(pl[:, 2] - a[:, 2])
    side = np.abs(rad - b[:, 0]) < np.minimum(dz_top, dz_bot)
    nl = np.zeros_like(pl)
    safe = np.maximum(rad, 1e-12)
    nl[:, 0] = np.where(side, rx / safe, 0.0)
    nl[:, 1] = np.where(side, ry / safe, 0.0)
    nl[:, 2] = np.where(side, 0.0, np.where(dz_top < dz_bot, 1.0, -1.0))
    u = np.where(side, b[:, 0] * np.arctan2(ry, rx), rx)
    v = np.where(side, pl[:, 2] - a[:, 2], ry)
    return nl, u, v


def _checked_pose(name, m):
    m = np.asarray(m, np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite (4, 4) matrix, got shape {m.shape}")
    return m


def render(scene: Scene, cam_to_world: np.ndarray, K: np.ndarray, width: int, height: int,
           time: float = 0.0) -> dict:
    """Render one pinhole view. cam_to_world (4, 4) with camera x right, y down, z forward;
    K (3, 3) with pixel centres at integers. Returns image (H, W, 3) float32 in [0, 1],
    depth (H, W) float32 camera z in metres (0 where the ray sees the sky), material (H, W)
    int32."""
    K = np.asarray(K, np.float64)
    cam_to_world = _checked_pose("render: cam_to_world", cam_to_world)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"render: K must be (3, 3) with fx, fy > 0, got {K.tolist()}")
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f"render: width and height must be >= 1, got {width} x {height}")
    rays = pinhole_rays(cam_to_world, K, int(width), int(height))
    t, prim = cast(scene, rays, time)
    hits = surface(scene, rays, t, prim, time)
    colour, mat = tx.shade(scene, hits, 2.0 / (K[0, 0] + K[1, 1]))
    image = np.empty((width * height, 3), np.float32)
    image[hits["index"]] = colour
    sky = np.flatnonzero(prim.ravel() < 0)
    image[sky] = tx.sky_colour(scene, rays.dirs.reshape(-1, 3)[sky])
    material = np.zeros(width * height, np.int32)
    material[hits["index"]] = mat
    depth = np.where(np.isfinite(t), t, 0.0)
    return dict(image=image.reshape(height, width, 3).astype(np.float32),
                depth=depth.astype(np.float32), material=material.reshape(height, width))


def lidar_scan(scene: Scene, sensor_to_world: np.ndarray, time: float, elevations_deg,
               azimuth_step_deg: float, max_range: float, reflectance: np.ndarray) -> np.ndarray:
    """Points (N, 4) float32 (x, y, z, reflectance) in the sensor frame, ring by ring, for every
    ray hitting a surface within max_range. reflectance: (num_materials,) per material id."""
    rays = spherical_rays(_checked_pose("lidar_scan: sensor_to_world", sensor_to_world),
                          elevations_deg, azimuth_step_deg)
    t, prim = cast(scene, rays, time)
    ok = (prim >= 0) & (t <= max_range)
    prim_ok = np.where(ok, prim, -1)
    hits = surface(scene, rays, t, prim_ok, time)
    local = hits["dirs"] @ rays.world_to_sensor[:3, :3].T
    xyz = local * hits["t"][:, None]
    refl = np.asarray(reflectance, np.float64)[hits["material"]]
    return np.concatenate([xyz, refl[:, None]], 1).astype(np.float32)
