"""KITTI calibration, oxts and timestamps: parsing and the geometry built from them.

Calibration files are `key: v1 v2 ...` lines (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`,
`calib_imu_to_velo.txt`, odometry `calib.txt`). Rectified camera i is rectified camera 0
shifted by the translation encoded in `P_rect_0i = K_i [I | t_i]`; a point X in the velodyne
frame maps to rectified camera i as `[I | t_i] R_rect_00 [R | T]_velo_to_cam X`.

Intrinsics use jaxdepth's pixel convention: pixel centres at integer coordinates, so an image
of width W spans x in [-0.5, W - 0.5] and its centre is x = (W - 1) / 2.
"""
from __future__ import annotations

import datetime
import os
from typing import Dict, Optional, Tuple

import numpy as np

from jaxdepth.data.errors import CalibrationError

# The 30 values of an OXTS line, in file order (KITTI raw devkit, dataformat.txt).
OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu",
    "ax", "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu",
    "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode", "orimode")
OXTS_INDEX = {name: i for i, name in enumerate(OXTS_FIELDS)}

EARTH_RADIUS = 6378137.0            # devkit's Mercator radius (WGS84 semi-major axis), m
WGS84_E2 = 6.69437999014e-3         # WGS84 first eccentricity squared


# ----------------------------------------------------------------------------- parsing

def read_calib_file(path) -> Dict[str, np.ndarray]:
    """Parses a `key: values` calibration file into float64 vectors.

    Non-numeric values (`calib_time: 09-Jan-2012 13:57:47`) are skipped; a non-blank line
    without ':', or numbers that are NaN / Inf, raise CalibrationError naming file, line and
    key (`float()` accepts 'nan' and 'inf', which would otherwise surface much later as a
    diverged run or an empty ground-truth map).
    """
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError as err:
        raise CalibrationError(f"cannot read calibration file ({err.strerror})", path) from None
    out = {}
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        key, sep, value = text.partition(":")
        if not sep:
            raise CalibrationError(f"expected 'key: values', got {text!r}", path, number)
        try:
            values = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue  # dates and other text fields
        _require_finite(values, f"key {key.strip()!r}", path, number)
        out[key.strip()] = values
    return out


def _require_finite(values: np.ndarray, what: str, path, line=None) -> None:
    """CalibrationError naming `what` when `values` holds NaN or Inf."""
    bad = ~np.isfinite(values)
    if bad.any():
        raise CalibrationError(f"{what} has non-finite value(s) "
                               f"{sorted(set(values[bad].tolist()), key=str)} "
                               f"(at position {int(np.argmax(bad))})", path, line)


def calib_matrix(calib: Dict[str, np.ndarray], key: str, shape: Tuple[int, ...],
                 path="<calib>") -> np.ndarray:
    """`calib[key]` reshaped to `shape`; CalibrationError naming the file and key otherwise."""
    if key not in calib:
        raise CalibrationError(f"missing key {key!r}", path)
    value = calib[key]
    if value.size != int(np.prod(shape)):
        raise CalibrationError(f"{key!r} has {value.size} values, expected {shape}", path)
    return value.reshape(shape)


def rigid_from_RT(calib, path="<calib>") -> np.ndarray:
    """(4, 4) transform from the `R` (9 values) and `T` (3 values) keys of a calib file."""
    out = np.eye(4)
    out[:3, :3] = calib_matrix(calib, "R", (3, 3), path)
    out[:3, 3] = calib_matrix(calib, "T", (3,), path)
    return out


def read_oxts_file(path) -> np.ndarray:
    """One OXTS packet: (30,) float64 in `OXTS_FIELDS` order."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            text = fh.read()
    except OSError as err:
        raise CalibrationError(f"cannot read oxts file ({err.strerror})", path) from None
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise CalibrationError("oxts values are not numbers", path, 1) from None
    if values.size != len(OXTS_FIELDS):
        raise CalibrationError(f"oxts line has {values.size} values, expected 30", path, 1)
    bad = ~np.isfinite(values)
    if bad.any():
        raise CalibrationError(f"oxts field {OXTS_FIELDS[int(np.argmax(bad))]!r} is "
                               f"{values[bad][0]}", path, 1)
    return values


def _parse_stamp(text: str) -> float:
    """'2011-09-26 13:02:25.964389445' -> seconds since the Unix epoch (UTC), float64."""
    day, _, frac = text.strip().partition(".")
    whole = datetime.datetime.strptime(day, "%Y-%m-%d %H:%M:%S")
    whole = whole.replace(tzinfo=datetime.timezone.utc).timestamp()
    return whole + (float("0." + frac) if frac else 0.0)


def read_timestamps(path) -> np.ndarray:
    """(N,) float64 seconds: KITTI raw `timestamps.txt` (dates) or odometry `times.txt`."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as err:
        raise CalibrationError(f"cannot read timestamps ({err.strerror})", path) from None
    out = []
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            out.append(_parse_stamp(text) if ":" in text else float(text))
        except ValueError:
            raise CalibrationError(f"bad timestamp {text!r}", path, number) from None
        if not np.isfinite(out[-1]):
            raise CalibrationError(f"non-finite timestamp {text!r}", path, number)
    return np.asarray(out, dtype=np.float64)


def read_odometry_poses(path) -> np.ndarray:
    """KITTI odometry `poses/NN.txt`: (N, 4, 4) camera-0-to-world, one 3x4 row-major per line."""
    path = os.fspath(path)
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as err:
        raise CalibrationError(f"cannot read poses ({err})", path) from None
    if rows.shape[1] != 12:
        raise CalibrationError(f"pose lines have {rows.shape[1]} values, expected 12", path)
    finite = np.isfinite(rows).all(axis=1)
    if not finite.all():
        raise CalibrationError("pose has non-finite value(s)", path, int(np.argmin(finite)) + 1)
    out = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    out[:, :3, :4] = rows.reshape(-1, 3, 4)
    return out


# ----------------------------------------------------------------------------- intrinsics

def intrinsics_from_projection(P: np.ndarray) -> np.ndarray:
    """(3, 4) rectified projection K [I | t] -> (3, 3) K."""
    return np.array(P[:3, :3], dtype=np.float64)


def projection_offset(P: np.ndarray) -> np.ndarray:
    """(4, 4) rectified camera 0 -> rectified camera i: the translation t of P = K [I | t]."""
    out = np.eye(4)
    out[:3, 3] = np.linalg.solve(P[:3, :3], P[:3, 3])
    return out


def scale_intrinsics(K: np.ndarray, from_size: Tuple[int, int],
                     to_size: Tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image resized from (W0, H0) to (W, H) (cv2 / PIL resize geometry).

    With pixel centres at integers, x' = (x + 0.5) W / W0 - 0.5, so fx' = fx sx and
    cx' = (cx + 0.5) sx - 0.5 (likewise y). K: (..., 3, 3).
    """
    (w0, h0), (w, h) = from_size, to_size
    sx, sy = w / w0, h / h0
    A = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, dtype=np.float64)


def normalised_intrinsics(width: int, height: int, fx: float = 0.58, fy: float = 1.92,
                          cx: float = 0.5, cy: float = 0.5) -> np.ndarray:
    """Monodepth2's normalised KITTI intrinsics in pixels for a W x H image.

    Normalised coordinate u in [0, 1] spans the image, i.e. x = u W - 0.5 with pixel centres at
    integers; cx = 0.5 is therefore the exact centre (W - 1) / 2. (Monodepth2 multiplies by W
    and gets W / 2, half a pixel right of the centre of its own pixel grid.)
    """
    return np.array([[fx * width, 0.0, cx * width - 0.5],
                     [0.0, fy * height, cy * height - 0.5],
                     [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- oxts -> poses

def rotation_rpy(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (OXTS / devkit convention); (..., 3, 3)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    one, zero = np.ones_like(roll), np.zeros_like(roll)
    Rx = np.stack([one, zero, zero, zero, cr, -sr, zero, sr, cr], -1).reshape(roll.shape + (3, 3))
    Ry = np.stack([cp, zero, sp, zero, one, zero, -sp, zero, cp], -1).reshape(roll.shape + (3, 3))
    Rz = np.stack([cy, -sy, zero, sy, cy, zero, zero, zero, one], -1).reshape(roll.shape + (3, 3))
    return Rz @ Ry @ Rx


def mercator_translation(lat, lon, alt, scale) -> np.ndarray:
    """Devkit Mercator position (x east, y north, z up) in metres; (..., 3).

    scale = cos(lat0): the projection is then metric near latitude lat0.
    """
    lat, lon, alt = (np.asarray(a, np.float64) for a in (lat, lon, alt))
    x = scale * np.deg2rad(lon) * EARTH_RADIUS
    y = scale * EARTH_RADIUS * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))
    return np.stack(np.broadcast_arrays(x, y, alt), axis=-1)


def oxts_to_poses(oxts: np.ndarray, lat0: Optional[float] = None) -> np.ndarray:
    """OXTS packets (N, 30) -> (N, 4, 4) IMU-to-world poses, world = the first IMU frame.

    Devkit convention (convertOxtsToPose): Mercator translation with scale cos(lat0) (lat0
    defaults to the first packet's latitude), R = Rz(yaw) Ry(pitch) Rx(roll), and every pose
    premultiplied by the inverse of the first so that pose 0 is the identity.
    """
    oxts = np.atleast_2d(np.asarray(oxts, np.float64))
    if lat0 is None:
        lat0 = oxts[0, 0]
    scale = np.cos(np.deg2rad(lat0))
    poses = np.tile(np.eye(4), (oxts.shape[0], 1, 1))
    poses[:, :3, :3] = rotation_rpy(oxts[:, 3], oxts[:, 4], oxts[:, 5])
    poses[:, :3, 3] = mercator_translation(oxts[:, 0], oxts[:, 1], oxts[:, 2], scale)
    return np.linalg.inv(poses[0]) @ poses


def relative_camera_poses(world_from_cam: np.ndarray, target: int = 0) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses -> (N, 4, 4) target camera -> camera i transforms."""
    return np.linalg.inv(world_from_cam) @ world_from_cam[target]


def imu_poses_to_camera(world_from_imu: np.ndarray, cam_from_imu: np.ndarray) -> np.ndarray:
    """(N, 4, 4) IMU-to-world -> camera-to-world for a camera rigidly mounted at cam_from_imu."""
    return world_from_imu @ np.linalg.inv(cam_from_imu)


# ----------------------------------------------------------------------------- GPS

def geodetic_to_ecef(lat, lon, alt) -> np.ndarray:
    """WGS84 latitude / longitude (degrees) and altitude (m) -> Earth-centred coordinates."""
    lat, lon = np.deg2rad(np.asarray(lat, np.float64)), np.deg2rad(np.asarray(lon, np.float64))
    alt = np.asarray(alt, np.float64)
    n = EARTH_RADIUS / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(n + alt) * np.cos(lat) * np.cos(lon),
                     (n + alt) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + alt) * np.sin(lat)], axis=-1)


def gps_to_local_enu(lat, lon, alt, lat0, lon0, alt0) -> np.ndarray:
    """GPS fixes -> (..., 3) metres (east, north, up) in the tangent plane at (lat0, lon0, alt0).

    Exact WGS84 conversion through ECEF, so distances between frames are metric; the
    difference is taken before the rotation, which keeps precision (ECEF values are ~6.4e6 m).
    """
    d = geodetic_to_ecef(lat, lon, alt) - geodetic_to_ecef(lat0, lon0, alt0)
    p, l = np.deg2rad(lat0), np.deg2rad(lon0)
    R = np.array([[-np.sin(l), np.cos(l), 0.0],
                  [-np.sin(p) * np.cos(l), -np.sin(p) * np.sin(l), np.cos(p)],
                  [np.cos(p) * np.cos(l), np.cos(p) * np.sin(l), np.sin(p)]])
    return d @ R.T
