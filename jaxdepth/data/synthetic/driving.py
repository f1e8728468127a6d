"""Procedural driving scenes written in the KITTI raw format (the embedded default data).

A straight street in a road frame (x along the road, y left, z up, road plane z = 0): asphalt
with lane markings, kerbs, sidewalks, building facades (brick with windows, or nearly blank on
purpose), blank walls, hedges, trees, poles, signs, parked cars, and cars that move on their
own (one ahead at about the camera's speed, the "holes" case; oncoming ones). A vehicle drives
the right lane at 8-12 m/s with small smooth yaw, pitch and roll, at 10 fps; camera 2 sits
1.65 m above the road and sees KITTI's normalised intrinsics (fx 0.58 W, fy 1.92 H,
cx 0.5 W, cy 0.5 H). Images, exact depth, material ids and a 64-beam velodyne scan come from
the ray caster in `render`; files follow `kitti_files`.

Layout under `out_dir` (KITTI raw, plus two documented extras):
    <date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    <date>/<date>_drive_<NNNN>_sync/image_02/data/<10 digits>.png (.jpg with jpg=True),
        image_02/timestamps.txt, image_03/... (right_camera=True),
        velodyne_points/data/<10 digits>.bin, velodyne_points/timestamps{,_start,_end}.txt,
        oxts/data/<10 digits>.txt, oxts/timestamps.txt, oxts/dataformat.txt
      extras: proj_depth/groundtruth/image_02/<10 digits>.png (dense exact depth, uint16,
        metres * 256, 0 = sky / beyond 256 m), material_02/data/<10 digits>.png (uint8 ids)
    splits/{train,val,test}_files.txt  Monodepth2 lines '<date>/<drive> <frame> <l|r>'

Notes for readers of these files (all as in real KITTI unless said otherwise):
- Images are written at width x height directly (no 1242 x 375 native size); K of camera 2 is
  `P_rect_02[:, :3]` = the normalised KITTI intrinsics times (W, H).
- `P_rect_0x` yields 0-based pixel coordinates (centres at integers): a velodyne point belongs
  to pixel round(u), round(v). Monodepth2's export subtracts 1 (MATLAB indexing), which here
  lands one pixel up-left.
- The velodyne sits 0.27 m behind camera 0, so its forward distance (Monodepth2's
  `vel_depth=True`) exceeds the camera-2 z-depth by about 0.27 m.
- `R_rect_00` is a small non-identity rotation; camera 2 is 0.06 m left of camera 0 and
  camera 3 0.48 m right of it (0.54 m baseline between 2 and 3).
- Timestamps are exactly 0.1 s apart; a scan is instantaneous at the frame time (no motion
  distortion) and noiseless; everything moving (cars) is evaluated at that same time.
- Poses: `summary["sequences"][k]["cam_to_world"]` (camera 2, road frame) and
  `world_to_mercator`, which maps the road frame to the devkit's oxts pose frame.

Material ids (`MATERIALS`; reflectance is the simulated velodyne intensity):

    id  name             reflectance  surface
    0   sky              -            no surface; depth 0 (invalid)
    1   road             0.25         asphalt road plane
    2   lane_marking     0.80         painted centre / lane lines on the road
    3   kerb             0.35         granite kerb between road and sidewalk
    4   sidewalk         0.30         paved sidewalk
    5   facade_textured  0.30         brick or plaster facade with windows
    6   facade_blank     0.40         nearly textureless painted facade (ambiguous on purpose)
    7   wall_blank       0.40         nearly textureless concrete wall
    8   car              0.50         parked (static) car
    9   car_moving       0.50         car moving independently of the world
    10  pole             0.45         street-light and sign poles
    11  sign             0.90         traffic-sign plates
    12  tree_trunk       0.20         tree trunks
    13  vegetation       0.15         tree crowns and hedges
    14  billboard        0.30         posters showing a photograph
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import shutil
import time as _time

import numpy as np
import tqdm

from jaxdepth.data.synthetic import kitti_files as kf
from jaxdepth.data.errors import DataError
from jaxdepth.data.synthetic import render as sr
from jaxdepth.data.synthetic import textures as tx
from jaxdepth.data.synthetic.street import build_street

MATERIALS = (("sky", 0.0), ("road", 0.25), ("lane_marking", 0.8), ("kerb", 0.35),
             ("sidewalk", 0.3), ("facade_textured", 0.3), ("facade_blank", 0.4),
             ("wall_blank", 0.4), ("car", 0.5), ("car_moving", 0.5), ("pole", 0.45),
             ("sign", 0.9), ("tree_trunk", 0.2), ("vegetation", 0.15), ("billboard", 0.3))
MATERIAL_IDS = {name: i for i, (name, _) in enumerate(MATERIALS)}
REFLECTANCE = np.array([r for _, r in MATERIALS])
DATE = "2011_01_01"
FPS = 10.0
CAMERA_HEIGHT = 1.65
LANE_Y = -1.6                       # right-lane centre (right-hand traffic), road frame
# HDL-64E-like: 32 upper beams +2 .. -8.33 deg, 32 lower beams -8.83 .. -24.8 deg.
VELO_ELEVATIONS = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])
VELO_AZIMUTH_STEP = 0.4             # degrees
VELO_MAX_RANGE = 120.0


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Smooth planar vehicle (IMU) motion in the road frame, closed form in t (seconds):
    x = v0 t - a/w (cos(w t + p) - cos p), y = y0 + sum_k B_k (sin(w_k t + p_k) - sin p_k),
    yaw = heading of the velocity (no side slip), pitch / roll = sums of small sines."""

    v0: float
    accel: tuple          # (a, w, p)
    lateral: np.ndarray   # (k, 3) rows (B, w, p)
    pitch: np.ndarray     # (k, 3) rows (amplitude rad, w, p)
    roll: np.ndarray
    y0: float
    height: float         # IMU height above the road

    def state(self, t) -> dict:
        """t (N,) -> pos, vel, acc (N, 3); rpy, rpy_rate (N, 3) (roll, pitch, yaw)."""
        t = np.asarray(t, np.float64)
        a, w, p = self.accel
        x = self.v0 * t - a / w * (np.cos(w * t + p) - np.cos(p))
        dx, ddx = self.v0 + a * np.sin(w * t + p), a * w * np.cos(w * t + p)
        B, wk, pk = (self.lateral[:, i, None] for i in range(3))
        y = self.y0 + (B * (np.sin(wk * t + pk) - np.sin(pk))).sum(0)
        dy = (B * wk * np.cos(wk * t + pk)).sum(0)
        ddy = -(B * wk ** 2 * np.sin(wk * t + pk)).sum(0)
        yaw = np.arctan2(dy, dx)
        dyaw = (dx * ddy - dy * ddx) / (dx * dx + dy * dy)

        def sines(rows):
            A, wr, pr = (rows[:, i, None] for i in range(3))
            return (A * np.sin(wr * t + pr)).sum(0), (A * wr * np.cos(wr * t + pr)).sum(0)

        (pi_, dpi), (ro, dro) = sines(self.pitch), sines(self.roll)
        z, zero = np.full_like(t, self.height), np.zeros_like(t)
        return dict(pos=np.stack([x, y, z], -1), vel=np.stack([dx, dy, zero], -1),
                    acc=np.stack([ddx, ddy, zero], -1), rpy=np.stack([ro, pi_, yaw], -1),
                    rpy_rate=np.stack([dro, dpi, dyaw], -1))

    def imu_to_world(self, t) -> np.ndarray:
        """(N, 4, 4) IMU-to-road-frame poses."""
        s = self.state(t)
        return np.stack([kf.rigid(kf.rpy_to_matrix(*r), p) for r, p in zip(s["rpy"], s["pos"])])


@dataclasses.dataclass(frozen=True)
class DrivingSequence:
    """One drive: its scene, vehicle trajectory, frame times and geodetic anchoring."""

    scene: sr.Scene
    trajectory: Trajectory
    times: np.ndarray         # (N,) seconds since the first frame
    calib: kf.KittiCalibration
    heading: float            # east-north-up yaw of the road's x axis (rad)
    lat0: float
    lon0: float
    alt0: float

    def imu_to_world(self) -> np.ndarray:
        return self.trajectory.imu_to_world(self.times)

    def cam_to_world(self, cam: int = 2) -> np.ndarray:
        """(N, 4, 4) rectified camera `cam` to road frame, x right, y down, z forward."""
        return self.imu_to_world() @ np.linalg.inv(self.calib.cam_from_imu(cam))

    def velo_to_world(self) -> np.ndarray:
        return self.imu_to_world() @ np.linalg.inv(self.calib.imu_to_velo)

    def world_to_mercator(self) -> np.ndarray:
        """(4, 4) road frame -> the devkit's metric frame (Mercator tx, ty with scale
        cos(lat0); altitude), where oxts poses live before normalising to the first frame."""
        scale = np.cos(np.deg2rad(self.lat0))
        tx0, ty0 = kf.mercator(self.lat0, self.lon0, scale)
        rz = kf.rpy_to_matrix(0.0, 0.0, self.heading)
        p0 = self.trajectory.state(self.times[:1])["pos"][0]
        return kf.rigid(rz, np.array([tx0, ty0, self.alt0]) - rz @ p0)

    def oxts(self) -> list:
        """Per frame, the 30 OXTS values consistent with the trajectory."""
        s = self.trajectory.state(self.times)
        m = self.world_to_mercator()
        scale = np.cos(np.deg2rad(self.lat0))
        rz = m[:3, :3]
        out = []
        for i in range(len(self.times)):
            p = m[:3, :3] @ s["pos"][i] + m[:3, 3]
            lat, lon = kf.inverse_mercator(p[0], p[1], scale)
            roll, pitch, yaw = s["rpy"][i]
            yaw = float(np.angle(np.exp(1j * (yaw + self.heading))))
            out.append(kf.oxts_values(lat, lon, p[2], (roll, pitch, yaw), s["rpy_rate"][i],
                                      rz @ s["vel"][i], rz @ s["acc"][i],
                                      pos_accuracy=0.03 + 0.01 * np.sin(0.7 * i),
                                      vel_accuracy=0.02 + 0.005 * np.cos(0.9 * i),
                                      numsats=10 + (i // 17) % 3))
        return out


def make_driving_sequence(seed: int, num_frames: int = 40, width: int = 640, height: int = 192,
                          index: int = 0) -> DrivingSequence:
    """Sequence `index` of dataset `seed`: deterministic from (seed, index)."""
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    rng = np.random.default_rng([seed, index])
    calib = kf.make_calibration(width, height)
    # IMU height such that the level camera 2 centre is CAMERA_HEIGHT above the road.
    cam_in_imu = np.linalg.inv(calib.cam_from_imu(2))[:3, 3]
    v0 = rng.uniform(8.5, 11.5)

    def sine(amp_lo, amp_hi, period_lo, period_hi):     # (amplitude, angular rate, phase)
        return [rng.uniform(amp_lo, amp_hi), 2 * np.pi / rng.uniform(period_lo, period_hi),
                rng.uniform(0, 2 * np.pi)]

    traj = Trajectory(
        v0=v0, accel=tuple(sine(0.2, 0.5, 5, 9)),
        lateral=np.array([sine(0.15, 0.35, 6, 10), sine(0.03, 0.08, 2.5, 4)]),
        pitch=np.array([sine(0.002, 0.005, 1.5, 3)]), roll=np.array([sine(0.002, 0.005, 2, 4)]),
        y0=LANE_Y, height=CAMERA_HEIGHT - cam_in_imu[2])
    times = np.arange(num_frames) / FPS
    x_end = traj.state(times[-1:])["pos"][0, 0]
    scene = build_street(rng, tx.default_atlas(), x_min=-60.0, x_max=x_end + 180.0,
                         camera_speed=v0, duration=float(times[-1]), materials=MATERIAL_IDS,
                         lane_y=LANE_Y)
    # Around Karlsruhe, like KITTI; any heading of the street.
    return DrivingSequence(scene=scene, trajectory=traj, times=times, calib=calib,
                           heading=float(rng.uniform(-np.pi, np.pi)),
                           lat0=49.0 + rng.uniform(0.0, 0.03), lon0=8.38 + rng.uniform(0.0, 0.06),
                           alt0=110.0 + rng.uniform(0.0, 10.0))


def make_driving_world(seed: int, num_frames: int = 40) -> sr.Scene:
    """The scene of sequence 0 of `seed` (for rendering single frames in tests)."""
    return make_driving_sequence(seed, num_frames).scene


def render(scene: sr.Scene, cam_to_world, K, width: int, height: int, time: float = 0.0) -> dict:
    """image (H, W, 3) float32 [0, 1], depth (H, W) float32 camera z (0 = sky), material
    (H, W) int32 ids of `MATERIALS`. cam_to_world (4, 4), K (3, 3), pixel centres at integers."""
    return sr.render(scene, cam_to_world, K, width, height, time)


def velodyne_scan(scene: sr.Scene, velo_to_world, time: float = 0.0) -> np.ndarray:
    """(N, 4) float32 x, y, z, reflectance in the velodyne frame (x forward, y left, z up);
    an instantaneous 64-beam scan (no motion distortion), range <= VELO_MAX_RANGE."""
    return sr.lidar_scan(scene, velo_to_world, time, VELO_ELEVATIONS, VELO_AZIMUTH_STEP,
                         VELO_MAX_RANGE, REFLECTANCE)


# ----------------------------------------------------------------------------- output folder

MANIFEST = "synthetic.json"   # what a folder holds: generator kind, settings, top-level entries


def read_manifest(out_dir: str):
    """The manifest of a generated folder, or None when there is none."""
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.isfile(path):
        return None
    try:
        with open(path, "r", encoding="utf-8") as fh:
            manifest = json.load(fh)
    except (OSError, ValueError) as err:
        raise DataError(f"unreadable manifest ({err}); delete the folder or choose another "
                        "one", path) from None
    if not isinstance(manifest, dict) or "kind" not in manifest:
        raise DataError("not a jaxdepth synthetic-data manifest", path)
    return manifest


def write_manifest(out_dir: str, kind: str, settings: dict, complete: bool) -> None:
    """Records what `out_dir` holds (deterministic bytes: same settings, same file)."""
    entries = sorted(set(os.listdir(out_dir)) | {MANIFEST}) if complete else []
    text = json.dumps({"kind": kind, "settings": settings, "complete": bool(complete),
                       "entries": entries}, indent=2, sort_keys=True) + "\n"
    kf.write_text(os.path.join(out_dir, MANIFEST), text)


def prepare_output_dir(out_dir: str, kind: str, settings: dict, overwrite: bool = False) -> None:
    """Makes `out_dir` ready for a synthetic dataset, never mixing two datasets' frames.

    Absent or empty: created. Holding the dataset of the same kind and settings: kept (the
    generator rewrites the same bytes). Holding a jaxdepth synthetic dataset with other
    settings: refused, or with `overwrite` replaced (its own entries deleted first). Holding
    anything else (another dataset, stray files): refused, whatever `overwrite` says.
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise DataError("is a file, not a folder", out_dir)
    present = sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []
    if not present:
        os.makedirs(out_dir, exist_ok=True)
        return
    manifest = read_manifest(out_dir)
    if manifest is None:
        more = f" and {len(present) - 1} more" if len(present) > 1 else ""
        raise DataError(f"holds {present[0]!r}{more} and is not a jaxdepth synthetic dataset "
                        f"(no {MANIFEST}): new frames would mix with what is there; choose an "
                        "empty or new folder", out_dir)
    if manifest["kind"] == kind and manifest.get("settings") == settings:
        return
    old = f"a synthetic {manifest['kind']} dataset ({_describe_settings(manifest)})"
    if not overwrite:
        raise DataError(f"holds {old}, not the {kind} data asked for "
                        f"({_describe_settings({'settings': settings})}): pass --overwrite to "
                        "replace it, or choose another folder", out_dir)
    ours = set(manifest.get("entries") or []) if manifest.get("complete") else set(present)
    foreign = [e for e in present if e not in ours]
    if foreign:
        raise DataError(f"holds {old} and also {foreign[0]!r}, which it did not write; "
                        "refusing to delete it: choose another folder", out_dir)
    for entry in present:      # the manifest last, so an interrupted delete stays recognised
        if entry != MANIFEST:
            path = os.path.join(out_dir, entry)
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    os.remove(os.path.join(out_dir, MANIFEST))


def _describe_settings(manifest: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted((manifest.get("settings") or {}).items()))


# Bytes per frame measured on the generator's output at 640x192 (PNG): image 1.24 B/px,
# depth 0.80 B/px, material 0.07 B/px, a velodyne scan ~0.91 MB whatever the image size;
# JPEG images ~0.3 B/px. Only used to tell the user what a generation will cost.
_BYTES_PER_PIXEL = {".png": 1.24 + 0.80 + 0.07, ".jpg": 0.30 + 0.80 + 0.07}
_SCAN_BYTES = 0.91e6


def estimate_driving_bytes(num_sequences: int, frames_per_sequence: int, width: int,
                           height: int, jpg: bool = False, right_camera: bool = False) -> float:
    """Approximate size on disk of `write_driving_dataset` with these arguments (bytes)."""
    cams = 2 if right_camera else 1
    per_frame = cams * width * height * _BYTES_PER_PIXEL[".jpg" if jpg else ".png"]
    return num_sequences * frames_per_sequence * (per_frame + _SCAN_BYTES)


def describe_driving_dataset(num_sequences: int, frames_per_sequence: int, width: int,
                             height: int, jpg: bool = False, right_camera: bool = False) -> str:
    """'8 sequences x 60 frames (480 frames) at 640x192, about 570 MB'."""
    size = estimate_driving_bytes(num_sequences, frames_per_sequence, width, height, jpg,
                                  right_camera)
    return (f"{num_sequences} sequences x {frames_per_sequence} frames "
            f"({num_sequences * frames_per_sequence} frames) at {width}x{height}, about "
            f"{size / 1e6:.0f} MB")


def write_driving_dataset(out_dir: str, *, num_sequences: int = 6, frames_per_sequence: int = 40,
                          width: int = 640, height: int = 192, seed: int = 0, jpg: bool = False,
                          right_camera: bool = False, val_sequences: int = 1,
                          test_sequences: int = 1, progress: bool = True,
                          overwrite: bool = False) -> dict:
    """Write `num_sequences` drives of `frames_per_sequence` frames in KITTI raw layout.

    Sequences are split whole: the last `test_sequences` are test, the `val_sequences`
    before them val, the rest train. Train / val lines only for frames with both neighbours;
    test lines for every frame (side 'l'); with right_camera, train / val also get 'r' lines.
    Same arguments -> byte-identical files. Returns a summary: paths, counts, K (3, 3), the
    calibration, per sequence the poses (road frame) and `world_to_mercator`, and timings.
    `out_dir` must be empty, absent or hold this very dataset; another synthetic dataset there
    is replaced only with `overwrite`, anything else is refused (`prepare_output_dir`).
    """
    if num_sequences <= val_sequences + test_sequences or min(val_sequences, test_sequences) < 0:
        raise ValueError(f"num_sequences={num_sequences} must exceed val_sequences="
                         f"{val_sequences} + test_sequences={test_sequences}")
    if frames_per_sequence < 3:
        raise ValueError(f"frames_per_sequence must be >= 3, got {frames_per_sequence}")
    settings = dict(num_sequences=num_sequences, frames_per_sequence=frames_per_sequence,
                    width=width, height=height, seed=seed, jpg=bool(jpg),
                    right_camera=bool(right_camera), val_sequences=val_sequences,
                    test_sequences=test_sequences)
    prepare_output_dir(out_dir, "driving", settings, overwrite)
    write_manifest(out_dir, "driving", settings, complete=False)
    ext = ".jpg" if jpg else ".png"
    date_dir = os.path.join(out_dir, DATE)
    kf.makedirs(date_dir, os.path.join(out_dir, "splits"))
    calib = kf.make_calibration(width, height)
    for name, text in calib.texts.items():
        kf.write_text(os.path.join(date_dir, name), text)
    cams = (2, 3) if right_camera else (2,)
    n_train = num_sequences - val_sequences - test_sequences
    splits = ["train"] * n_train + ["val"] * val_sequences + ["test"] * test_sequences
    sequences, t_render, t_scan = [], 0.0, 0.0
    bar = tqdm.tqdm(total=num_sequences * frames_per_sequence, disable=not progress,
                    desc="synthetic driving", unit="frame")
    for k in range(num_sequences):
        seq = make_driving_sequence(seed, frames_per_sequence, width, height, index=k)
        name = kf.drive_name(DATE, k + 1)
        root = os.path.join(out_dir, name)
        poses = {c: seq.cam_to_world(c) for c in cams}
        velo = seq.velo_to_world()
        dirs = [os.path.join(root, f"image_0{c}", "data") for c in cams]
        dirs += [os.path.join(root, "proj_depth", "groundtruth", f"image_0{c}") for c in cams]
        dirs += [os.path.join(root, f"material_0{c}", "data") for c in cams]
        dirs += [os.path.join(root, s, "data") for s in ("velodyne_points", "oxts")]
        kf.makedirs(*dirs)
        for i, t in enumerate(seq.times):
            stem = "%010d" % i
            for c in cams:
                t0 = _time.perf_counter()
                out = sr.render(seq.scene, poses[c][i], calib.K, width, height, t)
                t_render += _time.perf_counter() - t0
                kf.write_image(os.path.join(root, f"image_0{c}", "data", stem + ext),
                               out["image"], jpg)
                kf.write_depth_png(os.path.join(root, "proj_depth", "groundtruth",
                                                f"image_0{c}", stem + ".png"), out["depth"])
                kf.write_uint8_png(os.path.join(root, f"material_0{c}", "data", stem + ".png"),
                                   out["material"])
            t0 = _time.perf_counter()
            pts = velodyne_scan(seq.scene, velo[i], t)
            t_scan += _time.perf_counter() - t0
            kf.write_velodyne(os.path.join(root, "velodyne_points", "data", stem + ".bin"), pts)
            bar.update(1)
        for i, values in enumerate(seq.oxts()):
            kf.write_text(os.path.join(root, "oxts", "data", "%010d.txt" % i),
                          kf.oxts_line(values) + "\n")
        start = datetime.datetime(2011, 1, 1, 12, 0, 0) + datetime.timedelta(minutes=10 * k)
        stamps = kf.timestamp_lines(start, seq.times)
        for c in cams:
            kf.write_text(os.path.join(root, f"image_0{c}", "timestamps.txt"), stamps)
        kf.write_text(os.path.join(root, "oxts", "timestamps.txt"), stamps)
        kf.write_text(os.path.join(root, "oxts", "dataformat.txt"), kf.OXTS_DATAFORMAT)
        vdir = os.path.join(root, "velodyne_points")
        kf.write_text(os.path.join(vdir, "timestamps.txt"), stamps)
        kf.write_text(os.path.join(vdir, "timestamps_start.txt"),
                      kf.timestamp_lines(start, seq.times - 0.05))
        kf.write_text(os.path.join(vdir, "timestamps_end.txt"),
                      kf.timestamp_lines(start, seq.times + 0.05))
        sequences.append(dict(name=name, path=root, split=splits[k], frames=len(seq.times),
                              times=seq.times, cam_to_world=poses[2],
                              cam3_to_world=poses.get(3), velo_to_world=velo,
                              imu_to_world=seq.imu_to_world(),
                              world_to_mercator=seq.world_to_mercator()))
    bar.close()
    split_paths, counts = {}, {}
    for split in ("train", "val", "test"):
        chosen = [s for s in sequences if s["split"] == split]
        sides = "lr" if (right_camera and split != "test") else "l"
        lines = kf.split_lines([s["name"] for s in chosen], [s["frames"] for s in chosen],
                               need_neighbours=split != "test", sides=sides)
        split_paths[split] = os.path.join(out_dir, "splits", f"{split}_files.txt")
        kf.write_text(split_paths[split], "".join(line + "\n" for line in lines))
        counts[split] = len(lines)
    write_manifest(out_dir, "driving", settings, complete=True)
    frames = num_sequences * frames_per_sequence
    return dict(out_dir=out_dir, date=DATE, width=width, height=height, K=calib.K.copy(),
                calib=calib, sequences=sequences, splits=split_paths, counts=counts,
                frames=frames, seconds_per_frame=t_render / (frames * len(cams)),
                seconds_per_scan=t_scan / frames)
