"""From a `Config` to the training / validation loaders (and the synthetic data on demand)."""
from __future__ import annotations

import os
from typing import NamedTuple, Optional

import jax

from jaxdepth import methods
from jaxdepth.config import SCANNET_DATASETS, Config, ConfigError
from jaxdepth.data.augment import AugmentSettings
from jaxdepth.data.kitti import KITTIOdometryDataset, KITTIRawDataset
from jaxdepth.data.loader import BatchLoader
from jaxdepth.data.scannet import ScanNetDataset
from jaxdepth.data.splits import splits_dir
from jaxdepth.data.synthetic import driving as synthetic
from jaxdepth.data.synthetic import indoor as synthetic_scannet


class Loaders(NamedTuple):
    train: BatchLoader
    val: Optional[BatchLoader]
    steps_per_epoch: int


def scannet_scene_lists(root: str, which: str) -> list:
    """Where a ScanNet root keeps its scene list for 'train' / 'val' (ScanNet's own file
    names, scannetv2_<which>.txt, under splits/ or at the root)."""
    return [os.path.join(root, "splits", f"scannetv2_{which}.txt"),
            os.path.join(root, f"scannetv2_{which}.txt")]


def ensure_synthetic(cfg: Config, progress: bool = True) -> str:
    """Generates the synthetic driving data (or, for --dataset=synthetic_scannet, the indoor
    scenes in the ScanNet layout) into --data_path unless it is already there."""
    root = cfg.data.data_path
    if cfg.data.dataset == "synthetic_scannet":
        style = cfg.data.synthetic_room_style
        if os.path.isfile(scannet_scene_lists(root, "train")[0]):
            check_room_style(root, style)
            return root
        n = cfg.data.synthetic_sequences
        print(f"--data_path={root} does not hold the synthetic indoor scenes: generating "
              f"{n} rooms x {cfg.data.synthetic_frames} frames (ScanNet layout) there ...",
              flush=True)
        synthetic_scannet.write_indoor_dataset(
            root, num_scenes=n, frames_per_scene=cfg.data.synthetic_frames,
            width=cfg.data.synthetic_width, height=cfg.data.synthetic_height,
            seed=cfg.run.seed, val_scenes=max(1, n // 3),
            room_style=style, progress=progress)
        if style != "plain":   # what `check_room_style` reads back (as make_synthetic writes)
            synthetic.write_manifest(root, "indoor", synthetic_scannet.manifest_settings(
                n, cfg.data.synthetic_frames, cfg.data.synthetic_width,
                cfg.data.synthetic_height, max(1, n // 3), cfg.run.seed, style), complete=True)
        return root
    if os.path.isfile(os.path.join(root, "splits", "train_files.txt")):
        return root
    print(f"--data_path={root} does not hold the synthetic driving data: generating "
          + synthetic.describe_driving_dataset(
              cfg.data.synthetic_sequences, cfg.data.synthetic_frames, cfg.data.synthetic_width,
              cfg.data.synthetic_height, jpg=cfg.data.img_ext == ".jpg")
          + " there ...", flush=True)
    synthetic.write_driving_dataset(
        root, num_sequences=cfg.data.synthetic_sequences,
        frames_per_sequence=cfg.data.synthetic_frames, width=cfg.data.synthetic_width,
        height=cfg.data.synthetic_height, seed=cfg.run.seed, jpg=cfg.data.img_ext == ".jpg",
        val_sequences=1, test_sequences=max(1, cfg.data.synthetic_sequences // 5),
        progress=progress)
    return root


def check_room_style(root: str, style: str) -> None:
    """Refuses synthetic indoor data in `root` whose room style is not `style`: the manifest's
    'room_style' (written by bin/make_synthetic.py and by training's generation; absent =
    plain). Without a manifest the rooms are taken as plain (the only style that writes
    none)."""
    manifest = synthetic.read_manifest(root)
    held = ((manifest or {}).get("settings") or {}).get("room_style", "plain")
    if held != style:
        raise ConfigError(f"--synthetic_room_style={style}: --data_path={root} holds {held} "
                          "rooms; give the style another --data_path (it is generated there) "
                          f"or use --synthetic_room_style={held}")


def split_file(cfg: Config, which: str) -> str:
    """The split file for 'train' / 'val' / 'test': an explicit flag, <data_path>/splits/ for
    synthetic data, or splits/<split>/<which>_files.txt of the repository."""
    explicit = {"train": cfg.data.train_split_file, "val": cfg.data.val_split_file}.get(which)
    if explicit:
        if not os.path.isfile(explicit):
            raise ConfigError(f"--{which}_split_file={explicit}: no such file")
        return explicit
    if cfg.data.dataset in SCANNET_DATASETS:
        candidates = scannet_scene_lists(cfg.data.data_path, which)
        found = [c for c in candidates if os.path.isfile(c)]
        if found or which == "val":
            return found[0] if found else ""
        raise ConfigError(f"--dataset={cfg.data.dataset}: no scene list {which} in "
                          + ", ".join(candidates) + f" (or pass --{which}_split_file)")
    candidates = []
    if cfg.data.dataset == "synthetic":
        candidates.append(os.path.join(cfg.data.data_path, "splits", f"{which}_files.txt"))
    candidates += [os.path.join(cfg.data.data_path, "splits", cfg.data.split, f"{which}_files.txt"),
                   os.path.join(str(splits_dir()), cfg.data.split, f"{which}_files.txt")]
    for c in candidates:
        if os.path.isfile(c):
            return c
    if which == "val":
        return ""
    raise ConfigError(f"--split={cfg.data.split}: no {which}_files.txt in "
                      + ", ".join(candidates))


def make_scannet_dataset(cfg: Config, scene_list: str, *, train: bool, depth_gt=False):
    """ScanNet scenes under the VDN protocol (targets every 10th frame, poses_gt always)."""
    d = cfg.data
    augment = (AugmentSettings(color_jitter=d.color_jitter, flip=d.flip, zoom_prob=d.zoom_prob)
               if train else None)
    ds = ScanNetDataset(d.data_path, scene_list=scene_list, height=d.height, width=d.width,
                        frame_ids=tuple(d.frame_ids), load_depth=bool(depth_gt), augment=augment,
                        seed=cfg.run.seed)
    if not len(ds):
        raise ConfigError(f"--dataset={d.dataset}: no sample in {scene_list} satisfies the "
                          f"source rule ({ds.stats})")
    return ds


def make_dataset(cfg: Config, split_path: str, *, train: bool, depth_gt=False, **kwargs):
    """The dataset of a split; `kwargs`: further KITTI dataset options (the method's
    `loader_options`, the scale terms' `scale_options`)."""
    d = cfg.data
    if d.dataset in SCANNET_DATASETS:
        return make_scannet_dataset(cfg, split_path, train=train, depth_gt=depth_gt)
    if cfg.model.pose_source == "gt":    # KITTI raw: oxts; odometry: its pose files
        kwargs.setdefault("load_poses", True)
    common = dict(height=d.height, width=d.width, frame_ids=tuple(d.frame_ids),
                  img_ext=d.img_ext, is_train=train, skip_bad_samples=d.skip_bad_samples,
                  seed=cfg.run.seed)
    if train:
        common["augment"] = AugmentSettings(color_jitter=d.color_jitter, flip=d.flip,
                                            zoom_prob=d.zoom_prob)
    common.update(kwargs)
    if d.dataset in ("kitti", "synthetic"):
        return KITTIRawDataset(d.data_path, split_file=split_path, load_depth_gt=depth_gt,
                               **common)
    if d.dataset == "kitti_odom":
        return KITTIOdometryDataset(d.data_path, split_file=split_path, **common)
    raise ConfigError(f"--dataset={d.dataset}: unknown (kitti, kitti_odom, synthetic, scannet, "
                      "synthetic_scannet)")


def scale_options(cfg: Config) -> dict:
    """Dataset options the metric-scale terms need: oxts speed, timestamps and GPS (KITTI
    odometry: speed from its poses)."""
    if not (cfg.scale.velocity_weight > 0 or cfg.scale.gps_weight > 0):
        return {}
    return {"load_poses": True} if cfg.data.dataset == "kitti_odom" else {"load_oxts": True}


class RelativeTimes:
    """A dataset whose samples carry timestamps relative to their target frame.

    Absolute KITTI times (~1.3e9 s) keep no sub-second precision once the train step holds the
    batch in float32 (spacing 128 s); relative ones (< 1 s) keep ~1e-7 s.
    """

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self):
        return len(self.dataset)

    def __getattr__(self, name):  # the wrapped dataset's attributes (bad_samples, lines, ...)
        if name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def load(self, index: int, epoch: int = 0):
        sample = self.dataset.load(index, epoch)
        if sample.timestamps is not None:
            sample.timestamps = sample.timestamps - sample.timestamps[0]
        return sample

    def __getitem__(self, index: int):
        return self.load(index, 0)


def build_loaders(cfg: Config) -> Loaders:
    if cfg.data.dataset in ("synthetic", "synthetic_scannet"):
        ensure_synthetic(cfg, progress=cfg.run.progress)
    if not os.path.isdir(cfg.data.data_path):
        hint = (" (--dataset=synthetic_scannet generates indoor scenes in this layout)"
                if cfg.data.dataset == "scannet" else "")
        raise ConfigError(f"--data_path={cfg.data.data_path}: no such directory{hint}")
    pc, pi = jax.process_count(), jax.process_index()
    # what the method reads from a batch beyond the images (planes: superpixels)
    options = methods.get(cfg).loader_options()
    train_ds = make_dataset(cfg, split_file(cfg, "train"), train=True, **options,
                            **scale_options(cfg))
    if scale_options(cfg):
        train_ds = RelativeTimes(train_ds)
    bs = cfg.optim.batch_size
    if len(train_ds) < bs:
        raise ConfigError(f"--batch_size={bs}: larger than the training split "
                          f"({len(train_ds)} samples)")
    train = BatchLoader(train_ds, bs, seed=cfg.run.seed, shuffle=True, drop_last=True,
                        num_threads=cfg.data.num_threads, process_index=pi, process_count=pc)
    val = None
    val_path = split_file(cfg, "val")
    if val_path and cfg.run.val_every:
        # Synthetic data carry dense ground truth; KITTI raw validation uses the velodyne scan.
        gt = {"synthetic": "improved", "kitti_odom": False}.get(cfg.data.dataset, "velodyne")
        if cfg.data.dataset in SCANNET_DATASETS:
            gt = True
        val_ds = make_dataset(cfg, val_path, train=False, depth_gt=gt, **options)
        val_bs = max(pc, min(bs, len(val_ds)) // pc * pc)
        if len(val_ds) >= val_bs:
            val = BatchLoader(val_ds, val_bs, shuffle=False, drop_last=True,
                              num_threads=cfg.data.num_threads, process_index=pi,
                              process_count=pc)
    return Loaders(train, val, len(train))
