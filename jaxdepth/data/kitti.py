"""KITTI raw and KITTI odometry datasets read through Monodepth2's split files.

Raw layout (as Monodepth2's kitti_dataset.py):
`<data>/<date>/<date>_drive_<NNNN>_sync/image_0{2,3}/data/<10 digits>.{jpg,png}`,
calibration in `<data>/<date>/calib_{cam_to_cam,velo_to_cam,imu_to_velo}.txt`,
`oxts/data/<10 digits>.txt`, `image_0x/timestamps.txt`, improved ground truth in
`proj_depth/groundtruth/image_0x/`, synthetic material ids in `material_0x/data/`.
Odometry layout: `<data>/sequences/<NN>/image_{2,3}/<06d>.{png,jpg}`, `calib.txt` (P0..P3),
`times.txt`, and `<data>/poses/<NN>.txt`.

A dataset maps an index to a `Sample` (`get_sample(i, rng)`); `load(i, epoch)` draws the
sample's generator from (seed, epoch, i) and, with `skip_bad_samples`, replaces a sample that
fails to load by the next readable one, counting it in `bad_samples`.
"""
from __future__ import annotations

import logging
import os
import threading
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from jaxdepth.data import calib as C
from jaxdepth.data import gt_export, io
from jaxdepth.data.augment import AugmentSettings, sample_rng
from jaxdepth.data.errors import (CalibrationError, DataError, ImageError, MissingFrameError,
                                  SplitFileError)
from jaxdepth.data.sample import Sample, prepare_sample
from jaxdepth.data.splits import SplitLine, parse_split_lines, read_split_file
from jaxdepth.data.superpixels import SuperpixelSettings, superpixels_for_image

log = logging.getLogger(__name__)

_RAW_CAMERA = {"l": 2, "r": 3}


class _SplitDataset:
    """Split parsing, file pre-checks, caching and bad-sample bookkeeping shared by datasets."""

    def __init__(self, data_path, split_lines=None, split_file=None, *, height=192, width=640,
                 frame_ids=(0, -1, 1), img_ext=None, is_train=False,
                 augment: Optional[AugmentSettings] = None, intrinsics="calib",
                 load_poses=False, skip_bad_samples=False, seed=0, check_files=True,
                 superpixels: Optional[SuperpixelSettings] = None):
        self.data_path = os.fspath(data_path)
        self.superpixels = superpixels
        self.height, self.width = int(height), int(width)
        self.frame_ids = tuple(int(f) for f in frame_ids)
        if not self.frame_ids or self.frame_ids[0] != 0 or len(set(self.frame_ids)) != len(
                self.frame_ids):
            raise ValueError(f"frame_ids must be distinct with the target 0 first, got {frame_ids}")
        if intrinsics not in ("calib", "normalised"):
            raise ValueError(f"intrinsics must be 'calib' or 'normalised', got {intrinsics!r}")
        self.intrinsics = intrinsics
        self.is_train = bool(is_train)
        self.augment = (augment or AugmentSettings()) if self.is_train else None
        self.load_poses = bool(load_poses)
        self.skip_bad_samples = bool(skip_bad_samples)
        self.seed = int(seed)
        self.bad_samples: List[Tuple[str, str]] = []   # (sample or line, reason)
        self._bad_indices = set()
        self._lock = threading.Lock()
        self._cache: Dict = {}
        self._dirs = io.DirCache()

        if (split_lines is None) == (split_file is None):
            raise ValueError("give exactly one of split_lines or split_file")
        if split_file is not None:
            lines, errors = read_split_file(split_file, skip_bad=self.skip_bad_samples)
        elif split_lines and isinstance(split_lines[0], SplitLine):
            lines, errors = list(split_lines), []
        else:
            lines, errors = parse_split_lines(split_lines, "<split_lines>",
                                              skip_bad=self.skip_bad_samples)
        if split_file is not None and not lines and not errors:
            raise SplitFileError("the split file has no sample line (empty, or only blank "
                                 "and '#' lines)", split_file)
        for err in errors:
            self._record(None, str(err), str(err))
        self.img_ext = img_ext if img_ext else self._detect_ext(lines)
        self.lines = self._prescan(lines) if check_files else lines
        if split_file is not None and not self.lines:
            raise DataError(f"no usable sample: all {len(self.bad_samples)} line(s) were "
                            f"skipped; first: {self.bad_samples[0][1]}", split_file)
        if self.bad_samples:
            log.warning("%s: skipped %d bad sample(s); first: %s", type(self).__name__,
                        len(self.bad_samples), self.bad_samples[0][1])

    # -- bookkeeping
    def __len__(self):
        return len(self.lines)

    @property
    def num_bad_samples(self) -> int:
        return len(self.bad_samples)

    def bad_sample_report(self) -> str:
        """One line per skipped sample (empty string when none)."""
        return "".join(f"{name}: {reason}\n" for name, reason in self.bad_samples)

    def _record(self, index, name, reason):
        with self._lock:
            if index is not None and index in self._bad_indices:
                return
            if index is not None:
                self._bad_indices.add(index)
            self.bad_samples.append((name, reason))
        log.warning("bad sample %s skipped: %s", name, reason)

    def _cached(self, key, fn):
        with self._lock:
            if key in self._cache:
                return self._cache[key]
        value = fn()
        with self._lock:
            self._cache[key] = value
        return value

    def _detect_ext(self, lines) -> str:
        for ext in (".jpg", ".png"):
            try:
                if lines and os.path.isfile(self.image_path(lines[0], 0, ext)):
                    return ext
            except DataError:
                break  # a malformed first line is reported by the pre-scan
        return ".jpg"

    def _prescan(self, lines: List[SplitLine]) -> List[SplitLine]:
        keep = []
        for line in lines:
            try:
                self._check_line(line)
                keep.append(line)
            except DataError as err:
                if not self.skip_bad_samples:
                    raise
                self._record(None, str(line), str(err))
        return keep

    def _require_index(self, line: SplitLine, frame_id: int, what: str):
        if line.frame_index + frame_id < 0:
            raise MissingFrameError(f"{what} of '{line}' would be frame index "
                                    f"{line.frame_index + frame_id}", line.source, line.line)

    def _require(self, line: SplitLine, path: str, what: str):
        if not self._dirs.exists(path):
            raise MissingFrameError(f"{what} of '{line}' is missing: {path}", line.source,
                                    line.line)

    def _check_frame_sizes(self, line: SplitLine, frames, expected=None, source=None):
        """ImageError naming the frame's file unless every frame is `expected` = (W, H)
        (the calibration's image size, named by `source`), by default the target's size:
        the frames of a sample are stacked and warped into each other pixel for pixel."""
        if expected is None:
            expected, source = frames[0].shape[1::-1], "the size of the target frame"
        for fid, img in zip(self.frame_ids, frames):
            h, w = img.shape[:2]
            if (w, h) != tuple(expected):
                what = "target frame" if fid == 0 else f"frame {fid:+d}"
                raise ImageError(f"{what} is {w}x{h} pixels, expected {expected[0]}x"
                                 f"{expected[1]} ({source})", self.image_path(line, fid))

    # -- samples
    def get_sample(self, index: int, rng: Optional[np.random.Generator] = None) -> Sample:
        """Reads sample `index`; augmentation (when training) draws from `rng`.

        Raises a DataError subclass naming the split line and the file at fault.
        """
        line = self.lines[index]
        try:
            fields = self._read(line)
            if self.superpixels is not None:
                fields["superpixels"] = superpixels_for_image(
                    self.image_path(line, 0), fields["frames"][0], self.superpixels)
        except DataError as err:
            raise type(err)(f"sample '{line}': {err}", line.source, line.line) from err
        frames, K = fields.pop("frames"), fields.pop("K")
        sample = prepare_sample(frames, K, self.width, self.height,
                                rng=rng if self.augment is not None else None,
                                settings=self.augment, **fields)
        sample.index, sample.name = index, str(line)
        return sample

    def load(self, index: int, epoch: int = 0) -> Sample:
        """`get_sample` with the generator of (seed, epoch, index); with skip_bad_samples a
        failing sample is counted and replaced by the next readable one (index + 1, ...)."""
        n = len(self.lines)
        for k in range(n):
            j = (index + k) % n
            try:
                return self.get_sample(j, sample_rng(self.seed, epoch, j))
            except DataError as err:
                if not self.skip_bad_samples:
                    raise
                self._record(j, str(self.lines[j]), str(err))
        raise DataError(f"no readable sample among {n} ({self.num_bad_samples} bad)")

    def __getitem__(self, index: int) -> Sample:
        return self.load(index, 0)


class KITTIRawDataset(_SplitDataset):
    """KITTI raw drives by Monodepth2 split lines `<date>/<drive> <frame> <l|r>`.

    KITTIRawDataset(data_path, split_lines=None | split_file=None, *, height=192, width=640,
        frame_ids=(0, -1, 1), img_ext=None (auto: .jpg, else .png), is_train=False,
        augment=AugmentSettings(), intrinsics='calib' | 'normalised', load_oxts=False,
        load_poses=False, load_depth_gt=False, load_material=False, superpixels=None,
        skip_bad_samples=False, seed=0, check_files=True)

    Images: `l` -> image_02, `r` -> image_03, resized with INTER_AREA. K per sample from
    `P_rect_02` / `P_rect_03` scaled from the native image size to (width, height);
    'normalised' uses Monodepth2's fx 0.58, fy 1.92, cx = cy = 0.5 instead. load_oxts: speed
    (forward velocity vf of the target), per-frame timestamps (image_0x/timestamps.txt) and GPS
    in local metres (east, north, up) about the target. load_poses: target -> frame f from
    oxts (devkit Mercator poses, scale from the drive's first packet; imu -> velo -> cam0 ->
    R_rect_00 -> the camera offset of P_rect). load_depth_gt: True / 'improved' reads
    proj_depth/groundtruth/image_0x PNG / 256, 'velodyne' projects the scan into this camera;
    either is resized with nearest neighbour. superpixels: a `SuperpixelSettings`; the target
    frame's label map is read from its cache entry (jaxdepth.data.superpixels) or computed
    now, resized with nearest neighbour, augmented with the images. check_files: verify at
    construction that every file a sample needs exists (one listdir per folder).
    """

    def __init__(self, data_path, split_lines=None, split_file=None, *, load_oxts=False,
                 load_depth_gt: Union[bool, str] = False, load_material=False, **kwargs):
        self.load_oxts = bool(load_oxts)
        self.depth_source = {True: "improved", False: None}.get(load_depth_gt, load_depth_gt)
        if self.depth_source not in (None, "improved", "velodyne"):
            raise ValueError(f"load_depth_gt must be bool, 'improved' or 'velodyne', got "
                             f"{load_depth_gt!r}")
        self.load_material = bool(load_material)
        super().__init__(data_path, split_lines, split_file, **kwargs)

    # -- paths
    def drive_path(self, line: SplitLine, *parts) -> str:
        return os.path.join(self.data_path, line.folder, *parts)

    def image_path(self, line: SplitLine, frame_id: int, ext: Optional[str] = None) -> str:
        cam = _RAW_CAMERA[line.side]
        return self.drive_path(line, f"image_0{cam}", "data",
                               f"{line.frame_index + frame_id:010d}{ext or self.img_ext}")

    def _frame_file(self, line, frame_id, *parts_and_ext):
        *parts, ext = parts_and_ext
        return self.drive_path(line, *parts, f"{line.frame_index + frame_id:010d}{ext}")

    # -- calibration (cached per date / drive)
    def _calib(self, line: SplitLine) -> Dict[str, np.ndarray]:
        date = line.folder.split("/")[0]
        return self._cached(("calib", date), lambda: self._load_calib(date))

    def _load_calib(self, date: str) -> Dict[str, np.ndarray]:
        root = os.path.join(self.data_path, date)
        c2c_path = os.path.join(root, "calib_cam_to_cam.txt")
        c2c = C.read_calib_file(c2c_path)
        out = {"path": c2c_path, "P_rect_02": C.calib_matrix(c2c, "P_rect_02", (3, 4), c2c_path)}
        if "P_rect_03" in c2c:
            out["P_rect_03"] = C.calib_matrix(c2c, "P_rect_03", (3, 4), c2c_path)
        for cam in (2, 3):
            if f"S_rect_0{cam}" in c2c:
                out[f"S_rect_0{cam}"] = C.calib_matrix(c2c, f"S_rect_0{cam}", (2,), c2c_path)
        if self.load_poses or self.depth_source == "velodyne":
            out["R_rect_00"] = C.calib_matrix(c2c, "R_rect_00", (3, 3), c2c_path)
            v2c = os.path.join(root, "calib_velo_to_cam.txt")
            out["velo_to_cam"] = C.rigid_from_RT(C.read_calib_file(v2c), v2c)
        if self.load_poses:
            i2v = os.path.join(root, "calib_imu_to_velo.txt")
            out["imu_to_velo"] = C.rigid_from_RT(C.read_calib_file(i2v), i2v)
        return out

    def _projection(self, line: SplitLine) -> np.ndarray:
        cal, cam = self._calib(line), _RAW_CAMERA[line.side]
        if f"P_rect_0{cam}" not in cal:
            raise CalibrationError(f"missing key 'P_rect_0{cam}'", cal["path"])
        return cal[f"P_rect_0{cam}"]

    def _timestamps(self, line: SplitLine) -> Tuple[str, np.ndarray]:
        """(path, (N,) seconds): the camera's timestamps.txt, else the oxts one."""
        cam = _RAW_CAMERA[line.side]
        path = self.drive_path(line, f"image_0{cam}", "timestamps.txt")
        if not self._dirs.exists(path):
            path = self.drive_path(line, "oxts", "timestamps.txt")
        return path, self._cached(("times", path), lambda: C.read_timestamps(path))

    def _reference_latitude(self, line: SplitLine, oxts: np.ndarray) -> float:
        """Latitude of the drive's first oxts packet: the devkit's Mercator scale reference
        (the target's latitude if that file is absent; the two differ by < 1e-5 in scale)."""
        folder = self.drive_path(line, "oxts", "data")

        def first():
            try:
                names = sorted(n for n in os.listdir(folder) if n.endswith(".txt"))
            except OSError:
                names = []
            return C.read_oxts_file(os.path.join(folder, names[0]))[0] if names else None

        lat0 = self._cached(("lat0", folder), first)
        return float(oxts[0, 0]) if lat0 is None else lat0

    def _check_line(self, line: SplitLine):
        self._projection(line)
        cam = _RAW_CAMERA[line.side]
        for fid in self.frame_ids:
            what = "target frame" if fid == 0 else f"frame {fid:+d}"
            self._require_index(line, fid, what)
            self._require(line, self.image_path(line, fid), what)
            if self.load_oxts or self.load_poses:
                self._require(line, self._frame_file(line, fid, "oxts", "data", ".txt"),
                              f"oxts of {what}")
        if self.depth_source == "improved":
            self._require(line, self._frame_file(line, 0, "proj_depth", "groundtruth",
                                                 f"image_0{cam}", ".png"), "ground truth")
        if self.depth_source == "velodyne":
            self._require(line, self._frame_file(line, 0, "velodyne_points", "data", ".bin"),
                          "velodyne scan")
        if self.load_material:
            self._require(line, self._frame_file(line, 0, f"material_0{cam}", "data", ".png"),
                          "material ids")

    # -- reading
    def _read(self, line: SplitLine) -> dict:
        cam = _RAW_CAMERA[line.side]
        frames = [io.read_rgb(self.image_path(line, fid)) for fid in self.frame_ids]
        cal, P = self._calib(line), self._projection(line)
        size = cal.get(f"S_rect_0{cam}")
        if size is None:
            self._check_frame_sizes(line, frames)
        else:
            self._check_frame_sizes(line, frames, (round(size[0]), round(size[1])),
                                    f"S_rect_0{cam} of {cal['path']}")
        h0, w0 = frames[0].shape[:2]
        K = (C.intrinsics_from_projection(P) if self.intrinsics == "calib"
             else C.normalised_intrinsics(w0, h0))
        out = {"frames": frames, "K": K}
        if self.load_oxts or self.load_poses:
            oxts = np.stack([C.read_oxts_file(self._frame_file(line, fid, "oxts", "data", ".txt"))
                             for fid in self.frame_ids])
        if self.load_oxts:
            stamps_path, stamps = self._timestamps(line)
            idx = [line.frame_index + fid for fid in self.frame_ids]
            if max(idx) >= stamps.size:
                raise CalibrationError(f"timestamps end at frame {stamps.size - 1}, sample needs "
                                       f"{max(idx)}", stamps_path)
            out["timestamps"] = stamps[idx]
            out["speed"] = np.float32(oxts[0, C.OXTS_INDEX["vf"]])
            out["gps"] = C.gps_to_local_enu(oxts[:, 0], oxts[:, 1], oxts[:, 2],
                                            *oxts[0, :3]).astype(np.float32)
        if self.load_poses:
            R0 = np.eye(4)
            R0[:3, :3] = cal["R_rect_00"]
            cam_from_imu = C.projection_offset(P) @ R0 @ cal["velo_to_cam"] @ cal["imu_to_velo"]
            world_from_imu = C.oxts_to_poses(oxts, lat0=self._reference_latitude(line, oxts))
            out["poses"] = C.relative_camera_poses(
                C.imu_poses_to_camera(world_from_imu, cam_from_imu), target=0)
        if self.depth_source == "improved":
            out["depth"] = io.read_depth_png(self._frame_file(
                line, 0, "proj_depth", "groundtruth", f"image_0{cam}", ".png"))
        elif self.depth_source == "velodyne":
            scan = io.read_velodyne(self._frame_file(line, 0, "velodyne_points", "data", ".bin"))
            out["depth"] = gt_export.project_velodyne(
                scan, gt_export.velo_to_image_matrix(P, cal["R_rect_00"], cal["velo_to_cam"]),
                (h0, w0))
        if self.load_material:
            out["material"] = io.read_label_png(
                self._frame_file(line, 0, f"material_0{cam}", "data", ".png"))
        return out


class KITTIOdometryDataset(_SplitDataset):
    """KITTI odometry by split lines `<sequence> <frame> <l|r>` (Monodepth2's odom split: the
    folder field is the sequence number, e.g. `9 0 l` -> sequences/09/image_2/000000.png).

    K from P2 / P3 of the sequence's calib.txt; timestamps from times.txt; with load_poses the
    target -> frame f poses come from poses/<NN>.txt (camera 0 to world) moved to camera 2 / 3
    by the P2 / P3 offset, and `speed` is the central-difference speed of that camera.
    """

    def sequence(self, line: SplitLine) -> str:
        try:
            return f"{int(line.folder):02d}"
        except ValueError:
            raise SplitFileError(f"odometry folder field must be a sequence number, got "
                                 f"{line.folder!r}", line.source, line.line) from None

    def seq_path(self, line: SplitLine, *parts) -> str:
        return os.path.join(self.data_path, "sequences", self.sequence(line), *parts)

    def image_path(self, line: SplitLine, frame_id: int, ext: Optional[str] = None) -> str:
        cam = _RAW_CAMERA[line.side]
        return self.seq_path(line, f"image_{cam}",
                             f"{line.frame_index + frame_id:06d}{ext or self.img_ext}")

    def _projection(self, line: SplitLine) -> np.ndarray:
        path = self.seq_path(line, "calib.txt")
        cam = _RAW_CAMERA[line.side]
        return self._cached(("P", path, cam), lambda: C.calib_matrix(
            C.read_calib_file(path), f"P{cam}", (3, 4), path))

    def _poses(self, line: SplitLine) -> np.ndarray:
        path = os.path.join(self.data_path, "poses", f"{self.sequence(line)}.txt")
        return self._cached(("poses", path), lambda: C.read_odometry_poses(path))

    def _times(self, line: SplitLine) -> np.ndarray:
        path = self.seq_path(line, "times.txt")
        return self._cached(("times", path), lambda: C.read_timestamps(path))

    def _check_line(self, line: SplitLine):
        self._projection(line)
        for fid in self.frame_ids:
            what = "target frame" if fid == 0 else f"frame {fid:+d}"
            self._require_index(line, fid, what)
            self._require(line, self.image_path(line, fid), what)
        if self.load_poses:
            poses = self._poses(line)
            last = line.frame_index + max(self.frame_ids)
            if last >= poses.shape[0]:
                raise MissingFrameError(f"pose of frame {last} of '{line}' is missing "
                                        f"({poses.shape[0]} poses)", line.source, line.line)

    def _read(self, line: SplitLine) -> dict:
        frames = [io.read_rgb(self.image_path(line, fid)) for fid in self.frame_ids]
        self._check_frame_sizes(line, frames)
        h0, w0 = frames[0].shape[:2]
        P = self._projection(line)
        K = (C.intrinsics_from_projection(P) if self.intrinsics == "calib"
             else C.normalised_intrinsics(w0, h0))
        out = {"frames": frames, "K": K}
        idx = np.array([line.frame_index + fid for fid in self.frame_ids])
        times = self._times(line)
        if idx.max() >= times.size:
            raise CalibrationError(f"times end at frame {times.size - 1}, sample needs "
                                   f"{idx.max()}", self.seq_path(line, "times.txt"))
        out["timestamps"] = times[idx]
        if self.load_poses:
            cam_from_cam0 = C.projection_offset(P)
            world_from_cam = self._poses(line) @ np.linalg.inv(cam_from_cam0)
            out["poses"] = C.relative_camera_poses(world_from_cam[idx], target=0)
            i, n = line.frame_index, world_from_cam.shape[0]
            lo, hi = max(i - 1, 0), min(i + 1, n - 1, times.size - 1)
            dist = np.linalg.norm(world_from_cam[hi, :3, 3] - world_from_cam[lo, :3, 3])
            out["speed"] = np.float32(dist / max(times[hi] - times[lo], 1e-9))
        return out
