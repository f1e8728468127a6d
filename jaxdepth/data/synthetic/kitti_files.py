"""Writers for the KITTI raw format (calibration, OXTS, timestamps, images, velodyne, splits).

Conventions, as in the KITTI raw devkit:
- `calib_cam_to_cam.txt`: `P_rect_0x` (3x4) maps points in the *rectified camera-0* frame to
  pixels of camera x; `R_rect_00` rotates unrectified camera-0 coordinates into that frame;
  `calib_velo_to_cam.txt` maps velodyne to unrectified camera 0; `calib_imu_to_velo.txt` maps
  the OXTS unit to the velodyne. So a velodyne point X projects as
  `P_rect_02 @ R_rect_00 @ [R|T]_velo_to_cam @ X`, and the camera-2 pose is
  `T_world_imu @ inv(T_cam2_imu)` with `T_cam2_imu = [I|t2] R_rect_00 T_velo_to_cam T_imu_to_velo`,
  `t2 = K^-1 P_rect_02[:, 3]`.
- Pixel coordinates from `P_rect_0x` are 0-based with pixel centres at integers: the principal
  point is cx = 0.5 W, cy = 0.5 H exactly (KITTI's normalised intrinsics times the image size).
- OXTS: 30 space-separated values; position through the devkit's Mercator projection with
  scale = cos(lat of the drive's first frame); orientation R = Rz(yaw) Ry(pitch) Rx(roll) of
  the IMU frame (x forward, y left, z up) in east-north-up; accelerations are specific force
  (gravity included, az ~ +9.81 at rest), as the real sensor reports.
"""
from __future__ import annotations

import dataclasses
import datetime
import os

import cv2
import numpy as np

EARTH_RADIUS = 6378137.0        # devkit's er
GRAVITY = 9.81
STEREO_BASELINE = 0.54          # metres between cameras 0 and 1, and between 2 and 3
# t_x of P_rect_0x = K [I | t] per camera, KITTI-like: camera 2 is 6 cm left of camera 0.
CAM_X_OFFSET = {0: 0.0, 1: -STEREO_BASELINE, 2: 0.06, 3: 0.06 - STEREO_BASELINE}
OXTS_FIELDS = ("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu",
               "ax", "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu",
               "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode",
               "orimode")
# Level camera 2 for a level vehicle: IMU (x fwd, y left, z up) -> camera (x right, y down, z fwd).
IMU_TO_LEVEL_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def rotvec_to_matrix(w) -> np.ndarray:
    """Rodrigues: rotation vector (3,) radians -> (3, 3)."""
    w = np.asarray(w, np.float64)
    a = np.linalg.norm(w)
    if a < 1e-15:
        return np.eye(3)
    k = w / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def rpy_to_matrix(roll, pitch, yaw) -> np.ndarray:
    """KITTI devkit orientation Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), \
        np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rigid(r, t) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def _fmt(values) -> str:
    # + 0.0 turns -0.0 into 0.0, as in the devkit files.
    return " ".join("%e" % (float(v) + 0.0) for v in np.ravel(values))


def parse_calib(text: str, name: str = "<calib>") -> dict:
    """'key: v v v' lines -> {key: float64 array} (non-numeric values kept as str)."""
    out = {}
    for ln, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        if ":" not in line:
            raise ValueError(f"{name}:{ln}: expected 'key: values', got {line!r}")
        key, val = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(x) for x in val.split()])
        except ValueError:
            out[key.strip()] = val.strip()
    return out


@dataclasses.dataclass(frozen=True)
class KittiCalibration:
    """Calibration of one recording date, as parsed back from its own text (so the generator
    uses exactly the numbers a reader gets). K (3, 3) rectified intrinsics; P_rect (4, 3, 4);
    R_rect_00 (3, 3); velo_to_cam, imu_to_velo (4, 4); texts: file name -> contents."""

    width: int
    height: int
    K: np.ndarray
    P_rect: np.ndarray
    R_rect_00: np.ndarray
    velo_to_cam: np.ndarray
    imu_to_velo: np.ndarray
    texts: dict

    def cam_from_imu(self, cam: int) -> np.ndarray:
        """(4, 4) maps IMU points into rectified camera `cam` (0..3)."""
        t = np.linalg.solve(self.K, self.P_rect[cam][:, 3])
        rect = np.eye(4)
        rect[:3, :3] = self.R_rect_00
        return rigid(np.eye(3), t) @ rect @ self.velo_to_cam @ self.imu_to_velo


def make_calibration(width: int, height: int) -> KittiCalibration:
    """KITTI-like rig for images of width x height: cameras 0-3 with the KITTI offsets
    (CAM_X_OFFSET), small rectification and mounting rotations, and an IMU mounting chosen so
    that camera 2 looks exactly level when the vehicle is level."""
    fx, fy, cx, cy = 0.58 * width, 1.92 * height, 0.5 * width, 0.5 * height
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    r_rect = rotvec_to_matrix([0.0044, -0.0074, -0.0099])
    r_v2c = IMU_TO_LEVEL_CAMERA @ rotvec_to_matrix([0.0148, 0.0006, 0.0075])
    t_v2c = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
    r_i2v = (r_rect @ r_v2c).T @ IMU_TO_LEVEL_CAMERA
    t_i2v = np.array([-8.086759e-01, 3.195559e-01, -7.997231e-01])
    lines = ["calib_time: 01-Jan-2011 12:00:00", "corner_dist: " + _fmt([0.0995])]
    for cam in range(4):
        t = np.array([CAM_X_OFFSET[cam], 0.0, 0.0])
        P = K @ np.concatenate([np.eye(3), t[:, None]], 1)
        lines += [f"S_0{cam}: " + _fmt([width, height]), f"K_0{cam}: " + _fmt(K),
                  f"D_0{cam}: " + _fmt(np.zeros(5)), f"R_0{cam}: " + _fmt(np.eye(3)),
                  f"T_0{cam}: " + _fmt(r_rect.T @ t), f"S_rect_0{cam}: " + _fmt([width, height]),
                  f"R_rect_0{cam}: " + _fmt(r_rect), f"P_rect_0{cam}: " + _fmt(P)]
    texts = {
        "calib_cam_to_cam.txt": "\n".join(lines) + "\n",
        "calib_velo_to_cam.txt": "\n".join([
            "calib_time: 01-Jan-2011 12:00:00", "R: " + _fmt(r_v2c), "T: " + _fmt(t_v2c),
            "delta_f: " + _fmt([0, 0]), "delta_c: " + _fmt([0, 0])]) + "\n",
        "calib_imu_to_velo.txt": "\n".join([
            "calib_time: 01-Jan-2011 12:00:00", "R: " + _fmt(r_i2v), "T: " + _fmt(t_i2v)]) + "\n",
    }
    c = parse_calib(texts["calib_cam_to_cam.txt"])
    v = parse_calib(texts["calib_velo_to_cam.txt"])
    i = parse_calib(texts["calib_imu_to_velo.txt"])
    P_rect = np.stack([c[f"P_rect_0{k}"].reshape(3, 4) for k in range(4)])
    return KittiCalibration(
        width=width, height=height, K=P_rect[2][:, :3].copy(), P_rect=P_rect,
        R_rect_00=c["R_rect_00"].reshape(3, 3),
        velo_to_cam=rigid(v["R"].reshape(3, 3), v["T"]),
        imu_to_velo=rigid(i["R"].reshape(3, 3), i["T"]), texts=texts)


def mercator(lat, lon, scale):
    """Devkit latlonToMercator: degrees -> (tx, ty) metres."""
    tx = scale * np.deg2rad(lon) * EARTH_RADIUS
    ty = scale * EARTH_RADIUS * np.log(np.tan(np.pi * (90.0 + lat) / 360.0))
    return tx, ty


def inverse_mercator(tx, ty, scale):
    """(tx, ty) metres -> (lat, lon) degrees; exact inverse of `mercator`."""
    lon = np.rad2deg(tx / (scale * EARTH_RADIUS))
    lat = 360.0 / np.pi * np.arctan(np.exp(ty / (scale * EARTH_RADIUS))) - 90.0
    return lat, lon


OXTS_DATAFORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),  0 = level, positive = left side up (-pi..pi)
pitch: pitch angle (rad), 0 = level, positive = front down (-pi/2..pi/2)
yaw:   heading (rad),     0 = east,  positive = counter clockwise (-pi..pi)
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy: position accuracy (north/east in m)
vel_accuracy: velocity accuracy (north/east in m/s)
navstat:      navigation status
numsats:      number of satellites tracked by primary GPS receiver
posmode:      position mode of primary GPS receiver
velmode:      velocity mode of primary GPS receiver
orimode:      orientation mode of primary GPS receiver
"""


def oxts_values(lat, lon, alt, rpy, rpy_rate, vel_enu, acc_enu, pos_accuracy=0.03,
                vel_accuracy=0.02, numsats=10) -> list:
    """The 30 OXTS values of one frame. rpy, rpy_rate (3,) rad, rad/s; vel_enu, acc_enu (3,)
    east-north-up velocity and acceleration of the IMU (m/s, m/s^2)."""
    roll, pitch, yaw = rpy
    dr, dp, dy = rpy_rate
    R = rpy_to_matrix(roll, pitch, yaw)
    H = rpy_to_matrix(0.0, 0.0, yaw)          # heading frame, parallel to the earth surface
    v = np.asarray(vel_enu, np.float64)
    f = np.asarray(acc_enu, np.float64) + np.array([0.0, 0.0, GRAVITY])
    w_body = np.array([dr - dy * np.sin(pitch),
                       dp * np.cos(roll) + dy * np.cos(pitch) * np.sin(roll),
                       -dp * np.sin(roll) + dy * np.cos(pitch) * np.cos(roll)])
    vh, fb, fh, wh = H.T @ v, R.T @ f, H.T @ f, H.T @ (R @ w_body)
    return [lat, lon, alt, roll, pitch, yaw, v[1], v[0], *vh, *fb, *fh, *w_body, *wh,
            pos_accuracy, vel_accuracy, 4, int(numsats), 6, 6, 6]


def oxts_line(values) -> str:
    """Shortest round-trip repr for floats (readers recover the trajectory to float64)."""
    if len(values) != 30:
        raise ValueError(f"oxts_line: need 30 values, got {len(values)}")
    return " ".join(repr(float(x) + 0.0) for x in values[:25]) + " " + \
        " ".join(str(int(x)) for x in values[25:])


def timestamp_lines(start: datetime.datetime, times_s) -> str:
    """KITTI timestamps 'YYYY-MM-DD HH:MM:SS.fffffffff', one per line, start + t seconds."""
    base_ns = int(round((start - datetime.datetime(1970, 1, 1)).total_seconds())) * 10**9
    out = []
    for t in times_s:
        ns = base_ns + int(round(float(t) * 1e9))
        day = datetime.datetime(1970, 1, 1) + datetime.timedelta(seconds=ns // 10**9)
        out.append(day.strftime("%Y-%m-%d %H:%M:%S") + ".%09d" % (ns % 10**9))
    return "\n".join(out) + "\n"


def _write(path, ok):
    if not ok:
        raise OSError(f"could not write {path}")


def write_image(path: str, image: np.ndarray, jpg: bool) -> None:
    """image (H, W, 3) float in [0, 1] -> 8-bit PNG, or JPEG quality 92 with 4:2:0 chroma
    (the conversion Monodepth2's KITTI copies use)."""
    bgr = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)[..., ::-1]
    params = [cv2.IMWRITE_JPEG_QUALITY, 92, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
              cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420] if jpg else []
    _write(path, cv2.imwrite(path, np.ascontiguousarray(bgr), params))


def write_depth_png(path: str, depth: np.ndarray) -> None:
    """KITTI depth-benchmark format: uint16 PNG, metres * 256, 0 = invalid (also where the
    depth exceeds the 256 m the format can hold)."""
    q = np.round(np.asarray(depth, np.float64) * 256.0)
    q = np.where((depth > 0) & (q <= 65535), q, 0).astype(np.uint16)
    _write(path, cv2.imwrite(path, q))


def write_uint8_png(path: str, labels: np.ndarray) -> None:
    _write(path, cv2.imwrite(path, np.asarray(labels, np.uint8)))


def write_velodyne(path: str, points: np.ndarray) -> None:
    """points (N, 4) -> little-endian float32 x, y, z, reflectance."""
    np.ascontiguousarray(points, "<f4").tofile(path)


def write_text(path: str, text: str) -> None:
    with open(path, "w", newline="\n") as f:
        f.write(text)


def drive_name(date: str, drive: int) -> str:
    return f"{date}/{date}_drive_{drive:04d}_sync"


def split_lines(drives: list, frames: list, need_neighbours: bool, sides: str) -> list:
    """Monodepth2 split lines '<date>/<drive> <frame> <side>'. need_neighbours keeps frames
    whose index - 1 and index + 1 exist."""
    out = []
    for name, n in zip(drives, frames):
        first, last = (1, n - 1) if need_neighbours else (0, n)
        for i in range(first, last):
            out += [f"{name} {i} {s}" for s in sides]
    return out


def makedirs(*paths) -> None:
    for p in paths:
        os.makedirs(p, exist_ok=True)
