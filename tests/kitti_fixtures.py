"""Tiny hand-made KITTI-format trees for the data tests (raw drives and odometry sequences).

Calibration text uses the real KITTI syntax (values of the 2011_09_26 recording for the parts
the tests do not control). Geometry-sensitive fixtures use exact axis-permutation extrinsics
so expected poses are analytic.
"""
from __future__ import annotations

import os

import cv2
import numpy as np

DATE = "2011_09_26"
DRIVE = f"{DATE}/{DATE}_drive_0001_sync"

# Real 2011_09_26 values (rectified left colour camera) for the native-size fixtures.
KITTI_P_RECT_02 = np.array([[7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
                            [0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01],
                            [0.0, 0.0, 1.0, 2.745884e-03]])
KITTI_R_RECT_00 = np.array([[9.999239e-01, 9.837760e-03, -7.445048e-03],
                            [-9.869795e-03, 9.999421e-01, -4.278459e-03],
                            [7.402527e-03, 4.351614e-03, 9.999631e-01]])
KITTI_VELO_R = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04],
                         [1.480249e-02, 7.280733e-04, -9.998902e-01],
                         [9.998621e-01, 7.523790e-03, 1.480755e-02]])
KITTI_VELO_T = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
# velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd), exactly.
AXES_VELO_TO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def fmt(values) -> str:
    return " ".join(f"{v:.6e}" for v in np.ravel(values))


def small_P(width, height, tx=0.0, f=None):
    """A P_rect = K [I | t] for a small image, principal point near the centre."""
    f = f or 0.58 * width
    K = np.array([[f, 0, 0.5 * width - 0.3], [0, f, 0.5 * height + 0.2], [0, 0, 1.0]])
    return K @ np.hstack([np.eye(3), np.array([[tx], [0.0], [0.0]])])


def write_cam_to_cam(path, P2, P3=None, R_rect=None, size=None, drop=()):
    R_rect = np.eye(3) if R_rect is None else R_rect
    P3 = P2 if P3 is None else P3
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for cam in range(4):
        P = {2: P2, 3: P3}.get(cam, np.hstack([P2[:, :3], np.zeros((3, 1))]))
        lines += [f"S_0{cam}: 1.392000e+03 5.120000e+02",
                  f"K_0{cam}: {fmt(P[:, :3])}",
                  f"D_0{cam}: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02",
                  f"R_0{cam}: {fmt(np.eye(3))}", f"T_0{cam}: {fmt(np.zeros(3))}"]
        if size is not None:
            lines.append(f"S_rect_0{cam}: {fmt(size)}")
        lines += [f"R_rect_0{cam}: {fmt(R_rect if cam == 0 else np.eye(3))}",
                  f"P_rect_0{cam}: {fmt(P)}"]
    lines = [ln for ln in lines if ln.split(":")[0] not in drop]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def write_RT(path, R, T, stamp="15-Mar-2012 11:37:16", extra=True):
    lines = [f"calib_time: {stamp}", f"R: {fmt(R)}", f"T: {fmt(T)}"]
    if extra:
        lines += ["delta_f: 0.000000e+00 0.000000e+00", "delta_c: 0.000000e+00 0.000000e+00"]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def stamp(seconds: float) -> str:
    whole = int(seconds)
    return f"2011-09-26 13:02:{25 + whole:02d}.{int(round((seconds - whole) * 1e9)):09d}"


def oxts_line(lat, lon, alt, roll, pitch, yaw, vf):
    v = np.zeros(30)
    v[:6] = lat, lon, alt, roll, pitch, yaw
    v[8] = vf
    v[25:30] = 4, 10, 5, 5, 6  # navstat, numsats, posmode, velmode, orimode
    return " ".join(repr(float(x)) if i < 25 else str(int(x)) for i, x in enumerate(v))


def frame_image(i, width, height, cam=2, seed=0):
    """A textured frame whose mean encodes (frame, camera), so ordering is checkable."""
    rng = np.random.default_rng((seed, i, cam))
    img = rng.integers(0, 60, (height, width, 3)).astype(np.uint8)
    img[..., 0] += np.uint8(10 * i)
    img[..., 1] += np.uint8(40 * (cam - 2))
    return img


def write_image(path, img_rgb):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if path.endswith(".jpg") else []
    ok = cv2.imwrite(path, cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR), params)
    assert ok, path


def write_raw_drive(root, n_frames=5, width=48, height=24, ext=".png", speed=10.0,
                    dt=0.1, exact_axes=True, P2=None, P3=None, R_rect=None, lat0=49.0,
                    lon0=8.4, seed=0, drive=DRIVE, velodyne=False, size=True, depth=False,
                    image_fn=None):
    """A KITTI raw drive driving straight east at `speed` m/s (yaw 0, forward = east).

    exact_axes: imu = velo frame and velo -> cam an exact axis permutation (no rotation
    offsets), so relative camera poses are analytic. image_fn(i, cam) -> (H, W, 3) uint8
    replaces the random frames. Returns the P_rect_02 written.
    """
    date = drive.split("/")[0]
    P2 = small_P(width, height) if P2 is None else P2
    P3 = small_P(width, height, tx=-0.54) if P3 is None else P3
    base = os.path.join(root, drive)
    os.makedirs(base, exist_ok=True)
    write_cam_to_cam(os.path.join(root, date, "calib_cam_to_cam.txt"), P2, P3, R_rect,
                     size=(width, height) if size else None)
    if exact_axes:
        write_RT(os.path.join(root, date, "calib_velo_to_cam.txt"), AXES_VELO_TO_CAM,
                 np.array([0.0, -0.08, -0.27]))
        write_RT(os.path.join(root, date, "calib_imu_to_velo.txt"), np.eye(3),
                 np.array([-0.81, 0.32, -0.80]), extra=False)
    else:
        write_RT(os.path.join(root, date, "calib_velo_to_cam.txt"), KITTI_VELO_R, KITTI_VELO_T)
        write_RT(os.path.join(root, date, "calib_imu_to_velo.txt"), np.eye(3),
                 np.array([-0.81, 0.32, -0.80]), extra=False)
    earth = 6378137.0
    for sub in ("image_02", "image_03", "oxts"):
        os.makedirs(os.path.join(base, sub, "data"), exist_ok=True)
        with open(os.path.join(base, sub, "timestamps.txt"), "w") as fh:
            fh.write("".join(stamp(i * dt + 0.0123) + "\n" for i in range(n_frames)))
    for i in range(n_frames):
        name = f"{i:010d}"
        for cam in (2, 3):
            img = (image_fn or (lambda i, c: frame_image(i, width, height, c, seed)))(i, cam)
            write_image(os.path.join(base, f"image_0{cam}", "data", name + ext), img)
        d = speed * dt * i
        lon = lon0 + np.rad2deg(d / (earth * np.cos(np.deg2rad(lat0))))
        with open(os.path.join(base, "oxts", "data", name + ".txt"), "w") as fh:
            fh.write(oxts_line(lat0, lon, 110.0, 0.0, 0.0, 0.0, speed) + "\n")
        if velodyne:
            rng = np.random.default_rng((seed, i, 7))
            pts = np.concatenate([rng.uniform([-5, -10, -2], [40, 10, 2], (400, 3)),
                                  rng.uniform(0, 1, (400, 1))], 1).astype(np.float32)
            os.makedirs(os.path.join(base, "velodyne_points", "data"), exist_ok=True)
            pts.tofile(os.path.join(base, "velodyne_points", "data", name + ".bin"))
        if depth:
            rng = np.random.default_rng((seed, i, 9))
            gt = (rng.uniform(1, 80, (height, width)) * 256).astype(np.uint16)
            gt[rng.random((height, width)) < 0.5] = 0
            p = os.path.join(base, "proj_depth", "groundtruth", "image_02", name + ".png")
            os.makedirs(os.path.dirname(p), exist_ok=True)
            cv2.imwrite(p, gt)
    return P2


def write_odometry_sequence(root, seq=9, n_frames=5, width=40, height=16, ext=".png",
                            step=0.8, dt=0.1, seed=0):
    """sequences/<NN>/ with images, calib.txt, times.txt and poses/<NN>.txt for a camera-0
    trajectory moving `step` metres forward (+z) per frame."""
    base = os.path.join(root, "sequences", f"{seq:02d}")
    P0 = small_P(width, height)
    Ps = [P0, small_P(width, height, tx=-0.54), small_P(width, height, tx=0.06),
          small_P(width, height, tx=-0.47)]
    os.makedirs(base, exist_ok=True)
    with open(os.path.join(base, "calib.txt"), "w") as fh:
        for k, P in enumerate(Ps):
            fh.write(f"P{k}: {fmt(P)}\n")
        fh.write(f"Tr: {fmt(np.hstack([AXES_VELO_TO_CAM, np.zeros((3, 1))]))}\n")
    with open(os.path.join(base, "times.txt"), "w") as fh:
        fh.write("".join(f"{i * dt:.6e}\n" for i in range(n_frames)))
    os.makedirs(os.path.join(root, "poses"), exist_ok=True)
    with open(os.path.join(root, "poses", f"{seq:02d}.txt"), "w") as fh:
        for i in range(n_frames):
            M = np.hstack([np.eye(3), np.array([[0.0], [0.0], [step * i]])])
            fh.write(fmt(M) + "\n")
    for i in range(n_frames):
        for cam in (2, 3):
            write_image(os.path.join(base, f"image_{cam}", f"{i:06d}{ext}"),
                        frame_image(i, width, height, cam, seed))
    return Ps
