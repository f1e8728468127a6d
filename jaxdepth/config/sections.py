"""The training `Config`: frozen sections for data, model, loss, optimiser and run (the method
extensions' sections are in `jaxdepth.config.extensions`), `replace` and `validate`.

Every field is a `setting`: its default and its ``--help`` text in one place; the checks of a
section's fields are its ``validate*`` methods, beside them. Field names are unique across
sections, so each is one flag (``--batch_size`` sets ``cfg.optim.batch_size``).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.extensions import MultiFrameConfig, PlanesConfig, ScaleConfig, VDNConfig
from jaxdepth.config.fields import setting
from jaxdepth.data.splits import TRAIN_SPLITS

DATASETS = ("kitti", "kitti_odom", "synthetic", "scannet", "synthetic_scannet")
SCANNET_DATASETS = ("scannet", "synthetic_scannet")
SYNTHETIC_DATASETS = ("synthetic", "synthetic_scannet")   # generated into --data_path
# --method values: the methods `jaxdepth.methods` registers (kept jax-free here).
METHODS = ("monodepth2", "vdn", "photometric_uncertainty", "discrete", "self_teaching", "planes",
           "manydepth")
# Methods whose objective takes the source poses from `objectives.monodepth2.POSE_SOURCES`
# (with --pose_source=gt no pose network is built).
GT_POSE_METHODS = ("monodepth2", "vdn", "photometric_uncertainty", "discrete")
# Methods that warp no source frame (self-teaching regresses its teacher): they build no pose
# network and accept either --pose_source.
POSE_FREE_METHODS = ("self_teaching",)
# The methods whose disparity (location) heads are Monodepth2's sigmoid heads:
# --disp_restoring_bound acts on them.
SIGMOID_HEAD_METHODS = ("monodepth2", "vdn", "photometric_uncertainty")
# --disp_restoring_bound: those and ManyDepth (its teacher's and multi-frame network's heads).
RESTORING_HEAD_METHODS = SIGMOID_HEAD_METHODS + ("manydepth",)
# The methods --init_depth starts at a chosen depth: the sigmoid heads (and the self-teaching
# student's) through their bias, the discrete volume through its bins' logits
# (`objectives.discrete.mean_logits`).
INIT_DEPTH_METHODS = SIGMOID_HEAD_METHODS + ("discrete", "self_teaching")
# --sampling values: the keys of `jaxdepth.geometry.SAMPLING` (kept jax-free here).
SAMPLING_MODES = ("centers", "monodepth2_torch13")
# --synthetic_room_style values: `jaxdepth.data.synthetic.indoor.ROOM_STYLES` (kept free of
# the generator's imports here).
ROOM_STYLES = ("plain", "ambiguous")


@dataclass(frozen=True)
class DataConfig:
    """Dataset, splits, image size, augmentation."""
    dataset: str = setting(
        "kitti", "kitti | kitti_odom | synthetic | scannet (SensReader export, VDN protocol) | "
        "synthetic_scannet (indoor rooms in the ScanNet layout, generated when absent)")
    data_path: str = setting(
        "data/kitti", "root of the KITTI raw tree (or where synthetic data is generated)")
    split: str = setting(
        "eigen_zhou", "split name: a folder with train_files.txt / val_files.txt under splits/ "
        "(shipped: " + ", ".join(TRAIN_SPLITS) + ") or <data_path>/splits")
    train_split_file: str = setting(
        "", "explicit training split file (overrides --split)")
    val_split_file: str = setting("", "explicit validation split file (overrides --split)")
    height: int = setting(192, "training image height (multiple of 32)")
    width: int = setting(640, "training image width (multiple of 32)")
    frame_ids: tuple = setting((0, -1, 1), "frames of a sample relative to the target, "
                               "target first")
    img_ext: str = setting(".jpg", "image extension of the dataset (.jpg or .png)")
    num_threads: int = setting(2, "loader threads")
    skip_bad_samples: bool = setting(
        False, "skip (and count) unreadable samples instead of stopping")
    color_jitter: bool = setting(
        True, "Monodepth2's colour jitter (p = 0.5, one draw per sample)")
    flip: bool = setting(True, "horizontal flip augmentation (p = 0.5)")
    zoom_prob: float = setting(0.0, "probability of the zoom (centre-crop) augmentation")
    # synthetic data: generated into data_path when absent
    synthetic_sequences: int = setting(
        8, "synthetic data: number of sequences generated when absent")
    synthetic_frames: int = setting(60, "synthetic data: frames per sequence")
    synthetic_width: int = setting(640, "synthetic data: rendered width")
    synthetic_height: int = setting(192, "synthetic data: rendered height")
    synthetic_room_style: str = setting(
        "plain", "synthetic indoor rooms (--dataset=synthetic_scannet): plain | ambiguous "
        "(adds blank structure that is not a planar continuation of its surroundings: door "
        "recesses, boxes of the wall's colour, pillars, dark corners)", choices=ROOM_STYLES)

    def validate(self, cfg: Config) -> None:
        """Image size and frames."""
        for name, value in (("height", self.height), ("width", self.width)):
            if value <= 0 or value % 32:
                raise ConfigError(f"--{name}={value}: must be a positive multiple of 32 "
                                  "(the encoder downsamples 5 times)")
        frame_ids = self.frame_ids
        if 0 not in frame_ids or frame_ids[0] != 0:
            raise ConfigError(f"--frame_ids={list(frame_ids)}: the first frame must be 0 (target)")
        if len(set(frame_ids)) != len(frame_ids) or len(frame_ids) < 2:
            raise ConfigError(f"--frame_ids={list(frame_ids)}: need the target and >= 1 distinct "
                              "source")

    def validate_zoom(self, cfg: Config) -> None:
        if not 0.0 <= self.zoom_prob <= 1.0:
            raise ConfigError(f"--zoom_prob={self.zoom_prob}: must be in [0, 1]")

    def validate_dataset(self, cfg: Config) -> None:
        """The dataset, and the frames its protocol allows."""
        if self.dataset not in DATASETS:
            raise ConfigError(f"--dataset={self.dataset}: unknown ({', '.join(DATASETS)})")
        if self.synthetic_room_style != "plain" and self.dataset != "synthetic_scannet":
            raise ConfigError(f"--synthetic_room_style={self.synthetic_room_style}: a style of "
                              "the synthetic indoor rooms (--dataset=synthetic_scannet), not of "
                              f"--dataset={self.dataset}")
        if self.dataset in SCANNET_DATASETS and not set(self.frame_ids) <= {0, -1, 1}:
            raise ConfigError(f"--frame_ids={','.join(map(str, self.frame_ids))}: the ScanNet "
                              "protocol has one source before and one after the target (0,-1,1)")

    def validate_method_frames(self, cfg: Config) -> None:
        """The frames the method needs."""
        if cfg.loss.method == "manydepth" and -1 not in self.frame_ids:
            raise ConfigError(f"--frame_ids={','.join(map(str, self.frame_ids))}: "
                              "--method=manydepth needs frame -1 (the cost volume's lookup "
                              "frame)")


@dataclass(frozen=True)
class ModelConfig:
    """Networks, pretrained weights, disparity range, pose source."""
    num_layers: int = setting(18, "depth encoder ResNet depth (18, 34, 50)")
    pose_num_layers: int = setting(
        18, "pose encoder ResNet depth (18, 34, 50), or 0 for the small PoseCNN "
        "of Zhou et al. (Monodepth2's --pose_model_type posecnn)")
    weights_init: str = setting(
        "", "ImageNet ResNet weights (.npz) converted by bin/convert_weights.py, or a "
        "converted Monodepth2 model folder; empty = scratch (Monodepth2's "
        "values: pretrained = weights/resnet<num_layers>_imagenet.npz, "
        "scratch = empty)")
    scales: tuple = setting((0, 1, 2, 3), "decoder scales used in the loss")
    min_depth: float = setting(0.1, "minimum depth of the disparity range (m)")
    max_depth: float = setting(100.0, "maximum depth of the disparity range (m)")
    pose_source: str = setting(
        "net", "net: poses from the pose network | gt: the dataset's ground-truth poses "
        "(ScanNet protocol; KITTI from oxts), no pose network is built")
    init_depth: float = setting(
        0.0, "monodepth2 / vdn / photometric_uncertainty / discrete / self_teaching: "
        "initialise the disparity (location) heads' bias so that a fresh network predicts "
        "about this depth (metres; 0 = Monodepth2's initialisation, where the sigmoid starts "
        "at 0.5, i.e. about 2 min_depth; discrete: the bins' logits whose softmax has that "
        "mean disparity)")
    disp_restoring_bound: float = setting(
        0.0, "monodepth2 / vdn / photometric_uncertainty / manydepth: a disparity (location) "
        "head logit "
        "beyond +-this value gets a gradient back toward it (models.layers.restoring_sigmoid; "
        "the outputs stay the plain sigmoid's). "
        "Guards training from random weights against the state where the whole map sits at "
        "--min_depth or --max_depth with no gradient. 0 = off (Monodepth2); 12 reaches "
        "within 0.6 % of both depth bounds at the default range")
    disp_restoring_strength: float = setting(
        1e-3, "the pull per unit of logit beyond --disp_restoring_bound, per pixel")
    conv_weight_grad: str = setting(
        "xla", "the convolutions' kernel gradient in training: xla (XLA's own) | kernel "
        "(jaxdepth.kernels' native CPU kernel, compiled with the machine's C++ compiler on "
        "first use; equal to XLA's up to float32 summation order; falls back to xla, "
        "saying why, when it cannot be built)", choices=("xla", "kernel"))

    def validate(self, cfg: Config) -> None:
        """Encoders, depth range, scales."""
        if self.num_layers not in (18, 34, 50):
            raise ConfigError(f"--num_layers={self.num_layers}: must be 18, 34 or 50")
        if self.pose_num_layers not in (0, 18, 34, 50):
            raise ConfigError(f"--pose_num_layers={self.pose_num_layers}: must be 18, 34 or 50 "
                              "(ResNet pose encoder) or 0 (PoseCNN)")
        if not (0 < self.min_depth < self.max_depth):
            raise ConfigError(f"--min_depth={self.min_depth} --max_depth={self.max_depth}: need "
                              "0 < min < max")
        if self.conv_weight_grad not in ("xla", "kernel"):
            raise ConfigError(f"--conv_weight_grad={self.conv_weight_grad}: must be xla or "
                              "kernel")
        scales = self.scales
        if sorted(scales) != list(scales) or scales[0] != 0 or max(scales) > 3:
            raise ConfigError(f"--scales={list(scales)}: ascending subset of 0..3 starting at 0")

    def validate_poses(self, cfg: Config) -> None:
        """The initial depth and the pose source, against the method (and the scale terms
        that supervise the pose network)."""
        method = cfg.loss.method
        if self.disp_restoring_bound < 0 or self.disp_restoring_strength <= 0:
            raise ConfigError(f"--disp_restoring_bound={self.disp_restoring_bound} "
                              f"--disp_restoring_strength={self.disp_restoring_strength}: need "
                              "a bound >= 0 (0 = off) and a strength > 0")
        if self.disp_restoring_bound and method not in RESTORING_HEAD_METHODS:
            raise ConfigError(f"--disp_restoring_bound={self.disp_restoring_bound}: only for "
                              f"--method={' / '.join(RESTORING_HEAD_METHODS)}, not {method}")
        if self.init_depth and method not in INIT_DEPTH_METHODS:
            raise ConfigError(f"--init_depth={self.init_depth}: only for "
                              f"--method={' / '.join(INIT_DEPTH_METHODS)}, not {method}")
        if self.init_depth and not self.min_depth < self.init_depth < self.max_depth:
            raise ConfigError(f"--init_depth={self.init_depth}: must lie inside (--min_depth, "
                              f"--max_depth) = ({self.min_depth}, {self.max_depth})")
        if self.pose_source not in ("net", "gt"):
            raise ConfigError(f"--pose_source={self.pose_source}: net (pose network) or gt "
                              "(ground-truth poses of the dataset)")
        if self.pose_source != "gt" or method in POSE_FREE_METHODS:
            return
        if method not in GT_POSE_METHODS:
            raise ConfigError(f"--pose_source=gt: supported for --method "
                              f"{' / '.join(GT_POSE_METHODS)}, not {method}")
        if cfg.scale.velocity_weight > 0 or cfg.scale.gps_weight > 0:
            raise ConfigError("--pose_source=gt: the velocity / GPS terms supervise the pose "
                              "network, which ground-truth poses replace; set --velocity_weight=0 "
                              "--gps_weight=0")


@dataclass(frozen=True)
class LossConfig:
    """Method and photometric objective."""
    method: str = setting("monodepth2", "training method: " + " | ".join(METHODS))
    ssim_alpha: float = setting(   # 0: Monodepth2's --no_ssim
        0.85, "SSIM weight in the photometric error (0 = L1 only)")
    disparity_smoothness: float = setting(1e-3, "edge-aware smoothness weight")
    automask: bool = setting(True, "Monodepth2 auto-masking of static pixels")
    automask_warmup_epochs: int = setting(
        0, "with --automask, train this many epochs without it first: from "
        "random weights the identity wins most pixels and the automask "
        "keeps the networks there (0 = automask from the first step)")
    identity_noise: float = setting(
        1e-5, "std of the tie-breaking noise added to the identity errors")
    sampling: str = setting(   # one of SAMPLING_MODES
        "centers", "where the photometric warps read: centers (at the projected pixel, "
        "grid_sample with align_corners=True, as Monodepth2 on PyTorch 0.4.1 and "
        "ManyDepth) | monodepth2_torch13 (Monodepth2's code on PyTorch >= 1.3: "
        "x * W / (W - 1) - 0.5, likewise y; for loss-for-loss comparisons with such "
        "runs; monodepth2, vdn, planes and the uncertainty baselines)")

    def validate(self, cfg: Config) -> None:
        if self.automask_warmup_epochs < 0:
            raise ConfigError(f"--automask_warmup_epochs={self.automask_warmup_epochs}: must "
                              "be >= 0")

    def validate_sampling(self, cfg: Config) -> None:
        mode = self.sampling
        if mode not in SAMPLING_MODES:
            raise ConfigError(f"--sampling={mode}: unknown ({', '.join(SAMPLING_MODES)})")
        if mode != "centers" and self.method == "manydepth":
            raise ConfigError(f"--sampling={mode}: not for --method=manydepth, whose reference "
                              "code passes align_corners=True on every PyTorch (that is "
                              "--sampling=centers)")


@dataclass(frozen=True)
class OptimConfig:
    """Batch, learning rate, schedule."""
    batch_size: int = setting(12, "global batch size (split over all devices and processes)")
    learning_rate: float = setting(1e-4, "Adam learning rate")
    num_epochs: int = setting(20, "training epochs")
    scheduler_step_size: int = setting(
        15, "epochs before the learning rate is multiplied by --lr_decay")
    lr_decay: float = setting(0.1, "learning-rate decay factor")
    lr_warmup_epochs: int = setting(
        0, "epochs over which the learning rate rises linearly to --learning_rate (update k "
        "of the N = this * steps per epoch runs at (k + 1) / N of it; 0 = none, as "
        "Monodepth2). Not in the reference: Adam's first updates move each weight by about "
        "--learning_rate whatever the gradient's size; a warm-up makes them, and an early "
        "change of scale (the velocity term's snap), at a lower rate")
    max_steps: int = setting(0, "stop after this many steps (0 = full schedule)")

    def validate(self, cfg: Config) -> None:
        if self.batch_size <= 0:
            raise ConfigError(f"--batch_size={self.batch_size}: must be positive")
        if self.learning_rate <= 0:
            raise ConfigError(f"--learning_rate={self.learning_rate}: must be positive")
        if not 0 <= self.lr_warmup_epochs < self.num_epochs:
            raise ConfigError(f"--lr_warmup_epochs={self.lr_warmup_epochs}: must be at least 0 "
                              f"and below --num_epochs={self.num_epochs}")

    def validate_processes(self, cfg: Config) -> None:
        """The global batch splits evenly over the processes."""
        processes = cfg.run.num_processes
        if processes > 1 and self.batch_size % processes:
            raise ConfigError(f"--batch_size={self.batch_size}: must be divisible by "
                              f"--num_processes={processes}")


def lr_boundaries(optim: OptimConfig, steps_per_epoch: int) -> dict:
    """Step decay after `scheduler_step_size` full epochs.

    The decay boundary is counted in optimizer updates: update number
    `scheduler_step_size * steps_per_epoch` (0-based) is the first at the decayed rate, so the
    paper's 15 epochs at 1e-4 and 5 at 1e-5 hold exactly (PyTorch >= 1.1 with Monodepth2's
    call order decays one epoch early).
    """
    if optim.scheduler_step_size <= 0 or optim.scheduler_step_size >= optim.num_epochs:
        return {}
    return {optim.scheduler_step_size * steps_per_epoch: optim.lr_decay}


@dataclass(frozen=True)
class RunConfig:
    """Run directory, logging, checkpoints, multi-host."""
    run_dir: str = setting("runs/default", "run directory: checkpoints, logs, effective flags")
    seed: int = setting(0, "random seed (initialisation, data order, augmentation, noise)")
    resume: bool = setting(False, "resume from the latest checkpoint in --run_dir")
    overwrite: bool = setting(
        False, "start over in a --run_dir that already holds checkpoints (deletes them and "
        "its tensorboard logs); without it (or --resume) such a run_dir is refused")
    log_every: int = setting(50, "steps between scalar logs")
    image_every: int = setting(500, "steps between image logs")
    val_every: int = setting(1000, "steps between validation passes (0 = never)")
    val_batches: int = setting(0, "validation batches per pass (0 = all)")
    checkpoint_every: int = setting(1000, "steps between checkpoints")
    keep_checkpoints: int = setting(3, "number of latest checkpoints kept (plus the best)")
    progress: bool = setting(True, "show progress bars")
    # multi-host: passed to jax.distributed.initialize when num_processes > 1
    coordinator_address: str = setting("", "multi-host: host:port of process 0")
    num_processes: int = setting(1, "multi-host: number of processes")
    process_id: int = setting(0, "multi-host: index of this process")
    evaluate_after: bool = setting(   # the synthetic demo's table
        False, "evaluate on the test split after training and print a table")
    compilation_cache: str = setting(
        "auto", "persistent XLA compilation cache, so a rerun of the same config "
        "skips the compiles: auto ($JAX_COMPILATION_CACHE_DIR, else "
        "$XDG_CACHE_HOME/jaxdepth/xla, else ~/.cache/jaxdepth/xla), a folder, "
        "or off (always off with several processes)")

    def validate(self, cfg: Config) -> None:
        if cfg.data.dataset in SCANNET_DATASETS and self.evaluate_after:
            raise ConfigError(f"--evaluate_after: the Eigen-protocol table needs KITTI-layout "
                              f"data, not --dataset={cfg.data.dataset} (use bin/reconstruct.py)")


@dataclass(frozen=True)
class Config:
    """A training run's settings, one section per concern (each field also a flag)."""
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)
    vdn: VDNConfig = field(default_factory=VDNConfig)
    planes: PlanesConfig = field(default_factory=PlanesConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    multiframe: MultiFrameConfig = field(default_factory=MultiFrameConfig)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(d: dict) -> "Config":
        def build(cls, values):
            kwargs = {}
            for f in dataclasses.fields(cls):
                if f.name in values:
                    v = values[f.name]
                    kwargs[f.name] = tuple(v) if isinstance(v, list) else v
            return cls(**kwargs)

        return Config(**{f.name: build(f.default_factory, d.get(f.name, {}))
                         for f in dataclasses.fields(Config)})


def replace(cfg: Config, **sections) -> Config:
    """`replace(cfg, optim=dict(batch_size=2))`: a copy with some fields of some sections."""
    out = {}
    for name, changes in sections.items():
        out[name] = dataclasses.replace(getattr(cfg, name), **changes)
    return dataclasses.replace(cfg, **out)


def validate(cfg: Config) -> Config:
    """Checks the settings a run cannot recover from later; errors name the flag.

    The sections' checks run in this fixed order, so that a config with several errors
    always reports the same (first) one.
    """
    data, model, loss, optim = cfg.data, cfg.model, cfg.loss, cfg.optim
    for check in (data.validate, loss.validate, model.validate, optim.validate,
                  data.validate_zoom, optim.validate_processes, data.validate_dataset,
                  cfg.run.validate, model.validate_poses, cfg.vdn.validate, cfg.planes.validate,
                  cfg.scale.validate, cfg.multiframe.validate, data.validate_method_frames,
                  loss.validate_sampling):
        check(cfg)
    return cfg
