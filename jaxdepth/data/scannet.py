"""ScanNet scenes as exported by its SensReader, with the VDN training protocol (numpy + OpenCV).

Layout of one scene folder `<root>/<scene>/`:

    color/<i>.jpg                   colour frames (typically 1296 x 968)
    depth/<i>.png                   uint16 depth in millimetres, 0 = unknown (typically 640 x 480)
    pose/<i>.txt                    4 x 4 camera-to-world; rows of -inf / nan mark lost tracking
    intrinsic/intrinsic_color.txt   4 x 4, for the colour resolution
    intrinsic/intrinsic_depth.txt   4 x 4, for the depth resolution
    <scene>_vh_clean_2.ply          the ground-truth mesh
    material/<i>.png                optional, not in ScanNet: uint8 surface ids on the colour
                                    grid (jaxdepth's synthetic rooms; `read_material`)

Protocol (VDN §4.1): every 10th frame is a target; its sources are the
nearest frames backward and forward in time (searching outward from the target) whose pose
relative to the target has a translation in [5, 10] cm and a rotation of at most 5 degrees.
Frames with invalid poses are skipped and counted; a target without a qualifying source on
either side is skipped and counted. Images are resized to 384 x 256 with K scaled; the
ground-truth poses give `poses_gt` (target -> frame f), so no pose network is needed.

Scene lists (train / val splits) are text files: one scene name per line, blank lines and
`#` comments ignored; errors name the file and line.
"""
from __future__ import annotations

import dataclasses
import os
import re
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from jaxdepth.data import io
from jaxdepth.data.augment import AugmentSettings, sample_rng
from jaxdepth.data.calib import scale_intrinsics
from jaxdepth.data.errors import CalibrationError, DataError, MissingFrameError, SplitFileError
from jaxdepth.data.sample import Sample, prepare_sample

_SCENE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
_SAMPLE_FIELDS = ("images", "K", "poses_gt", "depth_gt")


# ----------------------------------------------------------------------------- files

def read_scene_list(path) -> List[Tuple[str, int]]:
    """Scene-list file -> [(scene name, 1-based line)], in file order.

    One name per line; text after `#` is a comment. SplitFileError (path:line) on a line with
    several fields, a name with characters other than letters, digits, `_ . -`, or a duplicate.
    """
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as err:
        raise SplitFileError(f"cannot read scene list ({err.strerror})", path) from None
    except UnicodeDecodeError:
        raise SplitFileError("scene list is not UTF-8 text", path) from None
    out, seen = [], {}
    for number, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        if len(text.split()) != 1 or not _SCENE_NAME.match(text):
            raise SplitFileError(f"expected one scene name per line, got {text!r}", path, number)
        if text in seen:
            raise SplitFileError(f"scene {text!r} already listed on line {seen[text]}", path,
                                 number)
        seen[text] = number
        out.append((text, number))
    return out


def read_matrix4(path, what: str = "matrix") -> np.ndarray:
    """(4, 4) float64 from a text file of 16 numbers (non-finite values are kept)."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            fields = fh.read().split()
    except FileNotFoundError:
        raise MissingFrameError(f"{what} file not found", path) from None
    except OSError as err:
        raise CalibrationError(f"cannot read {what} ({err.strerror})", path) from None
    try:
        values = np.array([float(v) for v in fields], np.float64)
    except ValueError:
        raise CalibrationError(f"{what} has a non-numeric entry", path) from None
    if values.size != 16:
        raise CalibrationError(f"{what} must have 16 numbers (4 x 4), found {values.size}", path)
    return values.reshape(4, 4)


def read_depth_mm(path) -> np.ndarray:
    """ScanNet depth PNG (uint16 millimetres) -> (H, W) float32 metres, 0 where unknown."""
    return io.read_uint16_png(path).astype(np.float32) * np.float32(1e-3)


# ----------------------------------------------------------------------------- geometry

def relative_motion(world_from_target: np.ndarray, world_from_source: np.ndarray):
    """(T target -> source (4, 4), translation in metres, rotation in degrees)."""
    T = np.linalg.solve(world_from_source, world_from_target)
    cos = 0.5 * (np.trace(T[:3, :3]) - 1.0)
    # Rounding pushes the trace of a near-identity rotation past 3: arccos would give nan.
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return T, float(np.linalg.norm(T[:3, 3])), float(angle)


def select_sources(poses: np.ndarray, valid: np.ndarray, target_stride: int = 10,
                   min_translation: float = 0.05, max_translation: float = 0.10,
                   max_rotation_deg: float = 5.0, max_offset: int = 30):
    """The protocol's (target, backward, forward) triples, as positions in the frame list.

    poses: (N, 4, 4) camera-to-world; valid: (N,) bool. Targets are positions 0, stride,
    2 stride, ...; each side is searched outward from the target, at most max_offset frames,
    for the first valid frame within the translation / rotation limits. Returns
    (triples (M, 3) int64, counts dict: targets, skipped_invalid_pose, skipped_no_source).
    """
    n = len(poses)
    triples, counts = [], {"targets": 0, "skipped_invalid_pose": 0, "skipped_no_source": 0}

    def search(t, step):
        for k in range(1, max_offset + 1):
            s = t + step * k
            if s < 0 or s >= n:
                return None
            if not valid[s]:
                continue
            _, dist, angle = relative_motion(poses[t], poses[s])
            if min_translation <= dist <= max_translation and angle <= max_rotation_deg:
                return s
        return None

    for t in range(0, n, target_stride):
        counts["targets"] += 1
        if not valid[t]:
            counts["skipped_invalid_pose"] += 1
            continue
        back, fwd = search(t, -1), search(t, +1)
        if back is None or fwd is None:
            counts["skipped_no_source"] += 1
            continue
        triples.append((t, back, fwd))
    return np.array(triples, np.int64).reshape(-1, 3), counts


def depth_to_image_grid(depth: np.ndarray, K_depth: np.ndarray, K_image: np.ndarray,
                        width: int, height: int) -> np.ndarray:
    """Resample a depth map onto an image grid of another intrinsics, nearest neighbour.

    depth: (H0, W0) metres with intrinsics K_depth; K_image: (3, 3) of the (height, width)
    output grid. The depth and colour cameras of ScanNet share centre and orientation (its
    extrinsics are identities), so a pixel maps by K_depth K_image^-1 and z is unchanged;
    averaging depth would invent values across occlusion boundaries. Outside: 0.
    """
    xs = np.arange(width, dtype=np.float64)
    ys = np.arange(height, dtype=np.float64)
    u = K_depth[0, 0] * (xs - K_image[0, 2]) / K_image[0, 0] + K_depth[0, 2]
    v = K_depth[1, 1] * (ys - K_image[1, 2]) / K_image[1, 1] + K_depth[1, 2]
    ui, vi = np.floor(u + 0.5).astype(np.int64), np.floor(v + 0.5).astype(np.int64)
    h0, w0 = depth.shape
    okx, oky = (ui >= 0) & (ui < w0), (vi >= 0) & (vi < h0)
    out = depth[np.clip(vi, 0, h0 - 1)[:, None], np.clip(ui, 0, w0 - 1)[None, :]]
    return np.where(oky[:, None] & okx[None, :], out, 0).astype(np.float32)


# ----------------------------------------------------------------------------- one scene

class ScanNetScene:
    """One exported scene: frame list, poses (invalid ones counted), intrinsics, file paths.

    frame_index: (N,) int64 file numbers in increasing order; poses: (N, 4, 4) float64
    camera-to-world (non-finite where invalid); valid: (N,) bool; K_color / K_depth (3, 3)
    for the native colour / depth resolutions.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.name = os.path.basename(os.path.normpath(self.path))
        color_dir = os.path.join(self.path, "color")
        if not os.path.isdir(color_dir):
            raise MissingFrameError("scene has no color/ folder", color_dir)
        numbers, exts = [], set()
        for entry in os.listdir(color_dir):
            stem, ext = os.path.splitext(entry)
            if ext.lower() in (".jpg", ".jpeg", ".png") and stem.isdigit():
                numbers.append(int(stem))
                exts.add(ext)
        if not numbers:
            raise MissingFrameError("no frames (<i>.jpg) in color/", color_dir)
        if len(exts) > 1:
            raise DataError(f"mixed colour file types {sorted(exts)}", color_dir)
        self._ext = exts.pop()
        self.frame_index = np.array(sorted(numbers), np.int64)
        intr = os.path.join(self.path, "intrinsic")
        self.K_color = read_matrix4(os.path.join(intr, "intrinsic_color.txt"), "intrinsics")[:3, :3]
        self.K_depth = read_matrix4(os.path.join(intr, "intrinsic_depth.txt"), "intrinsics")[:3, :3]
        for K, which in ((self.K_color, "color"), (self.K_depth, "depth")):
            if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
                raise CalibrationError("intrinsics must be finite with fx, fy > 0",
                                       os.path.join(intr, f"intrinsic_{which}.txt"))
        self.poses = np.stack([read_matrix4(self.pose_path(i), "pose") for i in self.frame_index])
        self.valid = np.isfinite(self.poses).all(axis=(1, 2))

    @property
    def num_invalid_poses(self) -> int:
        return int((~self.valid).sum())

    @property
    def mesh_path(self) -> str:
        """The ground-truth mesh, `<scene>_vh_clean_2.ply` (load with trimesh)."""
        return os.path.join(self.path, f"{self.name}_vh_clean_2.ply")

    def color_path(self, i: int) -> str:
        return os.path.join(self.path, "color", f"{int(i)}{self._ext}")

    def depth_path(self, i: int) -> str:
        return os.path.join(self.path, "depth", f"{int(i)}.png")

    def pose_path(self, i: int) -> str:
        return os.path.join(self.path, "pose", f"{int(i)}.txt")

    def material_path(self, i: int) -> str:
        """`material/<i>.png`: surface ids, written by jaxdepth's synthetic rooms only."""
        return os.path.join(self.path, "material", f"{int(i)}.png")

    @property
    def has_materials(self) -> bool:
        return os.path.isdir(os.path.join(self.path, "material"))

    def read_material(self, i: int) -> np.ndarray:
        """(H, W) int32 surface ids on the colour grid (`synthetic.indoor.MATERIALS`)."""
        path = self.material_path(i)
        if not os.path.isfile(path):
            raise MissingFrameError("no material ids for this frame", path)
        return io.read_label_png(path)

    def read_color(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB at native resolution; i is the file number."""
        return io.read_rgb(self.color_path(i))

    def read_depth(self, i: int) -> np.ndarray:
        """(H, W) float32 metres at native depth resolution, 0 where unknown."""
        return read_depth_mm(self.depth_path(i))


# ----------------------------------------------------------------------------- dataset

@dataclasses.dataclass(frozen=True)
class ScanNetProtocol:
    """Source selection of VDN §4.1 (max_offset is not stated in the paper: 1 s at 30 Hz)."""

    target_stride: int = 10
    min_translation: float = 0.05
    max_translation: float = 0.10
    max_rotation_deg: float = 5.0
    max_offset: int = 30


class ScanNetDataset:
    """Training / evaluation samples of ScanNet scenes under the VDN protocol.

    root: folder of scene folders; scenes: names, or scene_list: a scene-list file.
    frame_ids: (0, -1, 1) order of the frame axis (0 target, -1 backward, 1 forward source);
    a target needs both sources whatever frame_ids holds, so the sample list is the same.
    `ds[i]` is a dict of Batch fields (images (F, H, W, 3) float32 in [0, 1], K (3, 3),
    poses_gt (F, 4, 4) target -> frame f, identity for the target, depth_gt (H, W) metres),
    passed through `transform` when given. `load(i, epoch)` / `get_sample(i, rng)` return the
    shared `Sample` (with `augment` settings applied) for `jaxdepth.data.loader.BatchLoader`.
    `stats` counts frames, invalid poses and skipped targets.
    """

    def __init__(self, root, scenes: Optional[Sequence[str]] = None, scene_list=None, *,
                 height: int = 256, width: int = 384, frame_ids=(0, -1, 1),
                 protocol: ScanNetProtocol = ScanNetProtocol(), load_depth: bool = True,
                 transform: Optional[Callable[[Dict], Dict]] = None,
                 augment: Optional[AugmentSettings] = None, seed: int = 0):
        self.root = os.fspath(root)
        self.height, self.width = int(height), int(width)
        self.frame_ids = tuple(int(f) for f in frame_ids)
        if (not self.frame_ids or self.frame_ids[0] != 0 or len(set(self.frame_ids))
                != len(self.frame_ids) or not set(self.frame_ids) <= {0, -1, 1}):
            raise ValueError(f"frame_ids must be distinct values of (0, -1, 1) with 0 first, "
                             f"got {frame_ids}")
        if (scenes is None) == (scene_list is None):
            raise ValueError("give exactly one of scenes or scene_list")
        if scene_list is not None:
            named = [(name, os.fspath(scene_list), line) for name, line in
                     read_scene_list(scene_list)]
        else:
            named = [(name, None, None) for name in scenes]
        self.protocol, self.load_depth = protocol, bool(load_depth)
        self.transform, self.augment, self.seed = transform, augment, int(seed)
        self.scenes: List[ScanNetScene] = []
        self.stats = {"scenes": 0, "frames": 0, "invalid_poses": 0, "targets": 0,
                      "skipped_invalid_pose": 0, "skipped_no_source": 0}
        samples = []
        for name, source, line in named:
            folder = os.path.join(self.root, name)
            if not os.path.isdir(folder):
                raise DataError(f"scene {name!r} not found under {self.root}", source, line)
            scene = ScanNetScene(folder)
            triples, counts = select_sources(
                scene.poses, scene.valid, protocol.target_stride, protocol.min_translation,
                protocol.max_translation, protocol.max_rotation_deg, protocol.max_offset)
            for key, value in counts.items():
                self.stats[key] += value
            self.stats["scenes"] += 1
            self.stats["frames"] += len(scene.frame_index)
            self.stats["invalid_poses"] += scene.num_invalid_poses
            samples += [(len(self.scenes), tuple(int(v) for v in t)) for t in triples]
            self.scenes.append(scene)
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def sample_frames(self, index: int) -> Tuple[str, Tuple[int, ...]]:
        """(scene name, file numbers in frame_ids order) of sample `index`."""
        scene_id, (t, back, fwd) = self.samples[index]
        scene = self.scenes[scene_id]
        pos = {0: t, -1: back, 1: fwd}
        return scene.name, tuple(int(scene.frame_index[pos[f]]) for f in self.frame_ids)

    def get_sample(self, index: int, rng: Optional[np.random.Generator] = None) -> Sample:
        """Reads sample `index`; augmentation (when `augment` is set) draws from `rng`."""
        scene_id, (t, back, fwd) = self.samples[index]
        scene = self.scenes[scene_id]
        pos = [{0: t, -1: back, 1: fwd}[f] for f in self.frame_ids]
        numbers = [int(scene.frame_index[p]) for p in pos]
        poses = np.stack([relative_motion(scene.poses[t], scene.poses[p])[0] for p in pos])
        poses[0] = np.eye(4)  # exactly, not up to rounding
        try:
            frames = [scene.read_color(i) for i in numbers]
            depth = None
            if self.load_depth:
                h0, w0 = frames[0].shape[:2]
                K_img = scale_intrinsics(scene.K_color, (w0, h0), (self.width, self.height))
                depth = depth_to_image_grid(scene.read_depth(numbers[0]), scene.K_depth,
                                            K_img, self.width, self.height)
        except DataError as err:
            raise type(err)(f"sample '{scene.name} {numbers[0]}': {err.reason}", err.path,
                            err.line) from err
        sample = prepare_sample(frames, scene.K_color, self.width, self.height,
                                rng=rng if self.augment is not None else None,
                                settings=self.augment, depth=depth, poses=poses)
        sample.index, sample.name = index, f"{scene.name} {numbers[0]}"
        return sample

    def load(self, index: int, epoch: int = 0) -> Sample:
        """`get_sample` with the generator of (seed, epoch, index)."""
        return self.get_sample(index, sample_rng(self.seed, epoch, index))

    def __getitem__(self, index: int) -> Dict[str, np.ndarray]:
        sample = self.get_sample(index, None)
        out = {k: getattr(sample, k) for k in _SAMPLE_FIELDS if getattr(sample, k) is not None}
        return self.transform(out) if self.transform is not None else out
