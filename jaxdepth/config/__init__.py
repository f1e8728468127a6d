"""Frozen configuration dataclasses: the only form in which the library sees settings.

`jaxdepth.config.flags` turns absl flags into a `Config`; tests and research code build one
directly. Nothing below reads global state.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass, field


class ConfigError(ValueError):
    """A setting is invalid; the message names the flag (``--name``)."""


@dataclass(frozen=True)
class DataConfig:
    dataset: str = "kitti"             # one of DATASETS (kitti, ..., synthetic_scannet)
    data_path: str = "data/kitti"
    split: str = "eigen_zhou"          # a folder under splits/ (or under data_path/splits)
    train_split_file: str = ""         # overrides split/train_files.txt
    val_split_file: str = ""           # overrides split/val_files.txt
    height: int = 192
    width: int = 640
    frame_ids: tuple = (0, -1, 1)
    img_ext: str = ".jpg"
    num_threads: int = 2
    skip_bad_samples: bool = False
    color_jitter: bool = True
    flip: bool = True
    zoom_prob: float = 0.0
    # synthetic data: generated into data_path when absent
    synthetic_sequences: int = 8
    synthetic_frames: int = 60
    synthetic_width: int = 640
    synthetic_height: int = 192


@dataclass(frozen=True)
class ModelConfig:
    num_layers: int = 18
    pose_num_layers: int = 18
    weights_init: str = ""             # jaxdepth .npz of ImageNet ResNet weights; "" = scratch
    scales: tuple = (0, 1, 2, 3)
    min_depth: float = 0.1
    max_depth: float = 100.0
    pose_source: str = "net"           # net (pose network) | gt (batch.poses_gt, no pose network)
    init_depth: float = 0.0            # > 0: disparity heads start at this depth (monodepth2)


@dataclass(frozen=True)
class LossConfig:
    method: str = "monodepth2"
    ssim_alpha: float = 0.85           # 0 disables SSIM (Monodepth2's --no_ssim)
    disparity_smoothness: float = 1e-3
    automask: bool = True
    automask_warmup_epochs: int = 0    # train without the automask for this many epochs first
    identity_noise: float = 1e-5
    sampling: str = "centers"          # centers | monodepth2_torch13 (geometry.SAMPLING)


@dataclass(frozen=True)
class OptimConfig:
    batch_size: int = 12
    learning_rate: float = 1e-4
    num_epochs: int = 20
    scheduler_step_size: int = 15      # epochs at the initial rate before the decay
    lr_decay: float = 0.1
    max_steps: int = 0                 # > 0 stops earlier (smoke runs)


@dataclass(frozen=True)
class RunConfig:
    run_dir: str = "runs/default"
    seed: int = 0
    resume: bool = False
    overwrite: bool = False            # start over in a run_dir that holds checkpoints
    log_every: int = 50
    image_every: int = 500
    val_every: int = 1000
    val_batches: int = 0               # 0 = the whole validation split
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    progress: bool = True
    # multi-host: passed to jax.distributed.initialize when num_processes > 1
    coordinator_address: str = ""
    num_processes: int = 1
    process_id: int = 0
    # after training: evaluate on the test split and print a table (synthetic demo)
    evaluate_after: bool = False
    # persistent XLA compilation cache: auto (the user cache folder), a folder, or off
    compilation_cache: str = "auto"


@dataclass(frozen=True)
class VDNConfig:
    """Variational Depth Networks and the uncertainty baselines (--method vdn, ...)."""
    num_samples: int = 10              # posterior samples per training step (S)
    num_test_samples: int = 100        # samples for the depth variance at evaluation
    prior: str = "vamp"                # vamp | fixed (TN(0.5, 2.0))
    num_pseudo_inputs: int = 20        # VampPrior pseudo-images (K)
    kl_weight: float = 1e-2            # KL weight; both terms are per-pixel means
    sample_batch: int = 0              # samples per lax.map chunk (0 = one vmap over all S)
    scale_init: float = 0.02           # posterior scale at initialisation (scaled disparity)
    scale_gain: float = 0.05           # scale = clip(scale_init + scale_gain * linear head)
    num_bins: int = 128                # discrete-disparity bins
    teacher_checkpoint: str = ""       # self-teaching: trained Monodepth2 run


@dataclass(frozen=True)
class PlanesConfig:
    """Plane fitting: superpixels, Normal-2-Depth, superpixel and normal losses (--method planes;
    defaults: the paper's 4ch + N2D + continuous + normal loss)."""
    input_channels: int = 4            # 3 RGB | 4 + superpixel boundaries | 6 + mean colour
    superpixel_method: str = "felzenszwalb"   # felzenszwalb | slic
    felzenszwalb_scale: float = 120.0
    felzenszwalb_sigma: float = 0.8
    felzenszwalb_min_size: int = 80
    slic_segments: int = 100
    slic_compactness: float = 0.9
    slic_sigma: float = 0.8            # the paper prints 80, most likely a typo for 0.8
    n2d: bool = True                   # Normal-to-Depth: 3-channel plane head
    smoothness: str = "continuous"     # monodepth2 | binary | continuous
    binary_join_threshold: float = 0.0  # > 0: binary mask ignores edges with |dI| below it
    normal_loss_weight: float = 0.01   # alpha of Eq. 10 (0 = off; needs n2d)
    normal_loss_kind: str = "l1"       # l1 (Eq. 10) | std (per-superpixel std)


@dataclass(frozen=True)
class ScaleConfig:
    """Metric scale: velocity / GPS-to-scale supervision."""
    velocity_weight: float = 0.0       # PackNet velocity term (0.1 in the velocity configs)
    velocity_warmup_epochs: int = 0    # > 0: velocity_warmup_weight in the first epochs
    velocity_warmup_weight: float = 0.0
    gps_weight: float = 0.0            # G2S GPS-to-scale term
    gps_weight_schedule: str = "constant"  # constant | g2s_epoch (exp(epoch - num_epochs + 1))
    gps_drop_altitude: bool = False    # G2S on the horizontal distance only


@dataclass(frozen=True)
class MultiFrameConfig:
    """ManyDepth's adaptive cost volume (--method manydepth; defaults: its reference options)."""
    num_depth_bins: int = 96           # depth hypotheses of the cost volume
    hypotheses_per_step: int = 1       # cost volume: hypotheses warped at once (0: all)
    matching_border: int = 2           # samples this close to the lookup map's edge are invalid
    depth_bin_momentum: float = 0.99   # EMA weight of the old adaptive depth range
    min_depth_bin_init: float = 0.1    # initial adaptive range (m)
    max_depth_bin_init: float = 10.0
    static_camera_prob: float = 0.25   # per sample: lookup frame replaced by the target
    missing_frame_prob: float = 0.25   # per sample: lookup pose zeroed (empty cost volume)
    freeze_teacher_epoch: int = 15     # teacher, pose net and depth range frozen from here
    consistency_weight: float = 1.0    # L1 to the single-frame teacher on untrusted pixels
    multi_pose_gradient: bool = False  # true: the multi-frame loss also trains the pose net


@dataclass(frozen=True)
class Config:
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
    """Checks the settings a run cannot recover from later; errors name the flag."""
    d, m, o = cfg.data, cfg.model, cfg.optim
    for name, value in (("height", d.height), ("width", d.width)):
        if value <= 0 or value % 32:
            raise ConfigError(f"--{name}={value}: must be a positive multiple of 32 "
                              "(the encoder downsamples 5 times)")
    if 0 not in d.frame_ids or d.frame_ids[0] != 0:
        raise ConfigError(f"--frame_ids={list(d.frame_ids)}: the first frame must be 0 (target)")
    if len(set(d.frame_ids)) != len(d.frame_ids) or len(d.frame_ids) < 2:
        raise ConfigError(f"--frame_ids={list(d.frame_ids)}: need the target and >= 1 distinct source")
    if cfg.loss.automask_warmup_epochs < 0:
        raise ConfigError(f"--automask_warmup_epochs={cfg.loss.automask_warmup_epochs}: must "
                          "be >= 0")
    if m.num_layers not in (18, 34, 50):
        raise ConfigError(f"--num_layers={m.num_layers}: must be 18, 34 or 50")
    if m.pose_num_layers not in (0, 18, 34, 50):
        raise ConfigError(f"--pose_num_layers={m.pose_num_layers}: must be 18, 34 or 50 (ResNet "
                          "pose encoder) or 0 (PoseCNN)")
    if not (0 < m.min_depth < m.max_depth):
        raise ConfigError(f"--min_depth={m.min_depth} --max_depth={m.max_depth}: need 0 < min < max")
    if sorted(m.scales) != list(m.scales) or m.scales[0] != 0 or max(m.scales) > 3:
        raise ConfigError(f"--scales={list(m.scales)}: ascending subset of 0..3 starting at 0")
    if o.batch_size <= 0:
        raise ConfigError(f"--batch_size={o.batch_size}: must be positive")
    if o.learning_rate <= 0:
        raise ConfigError(f"--learning_rate={o.learning_rate}: must be positive")
    if not 0.0 <= d.zoom_prob <= 1.0:
        raise ConfigError(f"--zoom_prob={d.zoom_prob}: must be in [0, 1]")
    if cfg.run.num_processes > 1 and o.batch_size % cfg.run.num_processes:
        raise ConfigError(f"--batch_size={o.batch_size}: must be divisible by "
                          f"--num_processes={cfg.run.num_processes}")
    _validate_poses(cfg)
    _validate_vdn(cfg)
    _validate_planes(cfg)
    _validate_scale(cfg)
    _validate_multiframe(cfg)
    _validate_sampling(cfg)
    return cfg


DATASETS = ("kitti", "kitti_odom", "synthetic", "scannet", "synthetic_scannet")
SCANNET_DATASETS = ("scannet", "synthetic_scannet")
# --method values: the methods `jaxdepth.methods.base` registers (kept jax-free here).
METHODS = ("monodepth2", "vdn", "photometric_uncertainty", "discrete", "self_teaching", "planes",
           "manydepth")
# Methods whose objective takes the source poses from `objectives.monodepth2.POSE_SOURCES`.
GT_POSE_METHODS = ("monodepth2", "vdn")
# --sampling values: the keys of `jaxdepth.geometry.SAMPLING` (kept jax-free here).
SAMPLING_MODES = ("centers", "monodepth2_torch13")


def _validate_sampling(cfg: Config):
    mode = cfg.loss.sampling
    if mode not in SAMPLING_MODES:
        raise ConfigError(f"--sampling={mode}: unknown ({', '.join(SAMPLING_MODES)})")
    if mode != "centers" and cfg.loss.method == "manydepth":
        raise ConfigError(f"--sampling={mode}: not for --method=manydepth, whose reference "
                          "code passes align_corners=True on every PyTorch (that is "
                          "--sampling=centers)")


def _validate_poses(cfg: Config):
    d, m = cfg.data, cfg.model
    if d.dataset not in DATASETS:
        raise ConfigError(f"--dataset={d.dataset}: unknown ({', '.join(DATASETS)})")
    if d.dataset in SCANNET_DATASETS and not set(d.frame_ids) <= {0, -1, 1}:
        raise ConfigError(f"--frame_ids={','.join(map(str, d.frame_ids))}: the ScanNet protocol "
                          "has one source before and one after the target (0,-1,1)")
    if d.dataset in SCANNET_DATASETS and cfg.run.evaluate_after:
        raise ConfigError(f"--evaluate_after: the Eigen-protocol table needs KITTI-layout data, "
                          f"not --dataset={d.dataset} (use bin/reconstruct.py)")
    if m.init_depth and cfg.loss.method not in ("monodepth2", "vdn"):
        raise ConfigError(f"--init_depth={m.init_depth}: only for --method=monodepth2 / vdn")
    if m.init_depth and not m.min_depth < m.init_depth < m.max_depth:
        raise ConfigError(f"--init_depth={m.init_depth}: must lie inside (--min_depth, "
                          f"--max_depth) = ({m.min_depth}, {m.max_depth})")
    if m.pose_source not in ("net", "gt"):
        raise ConfigError(f"--pose_source={m.pose_source}: net (pose network) or gt "
                          "(ground-truth poses of the dataset)")
    if m.pose_source != "gt":
        return
    if cfg.loss.method not in GT_POSE_METHODS:
        raise ConfigError(f"--pose_source=gt: supported for --method "
                          f"{' / '.join(GT_POSE_METHODS)}, not {cfg.loss.method}")
    if cfg.scale.velocity_weight > 0 or cfg.scale.gps_weight > 0:
        raise ConfigError("--pose_source=gt: the velocity / GPS terms supervise the pose "
                          "network, which ground-truth poses replace; set --velocity_weight=0 "
                          "--gps_weight=0")


def _validate_planes(cfg: Config):
    p = cfg.planes
    if p.input_channels not in (3, 4, 6):
        raise ConfigError(f"--input_channels={p.input_channels}: must be 3, 4 or 6")
    if p.superpixel_method not in ("felzenszwalb", "slic"):
        raise ConfigError(f"--superpixel_method={p.superpixel_method}: felzenszwalb or slic")
    if p.smoothness not in ("monodepth2", "binary", "continuous"):
        raise ConfigError(f"--smoothness={p.smoothness}: monodepth2, binary or continuous")
    if p.normal_loss_kind not in ("l1", "std"):
        raise ConfigError(f"--normal_loss_kind={p.normal_loss_kind}: l1 or std")
    if p.normal_loss_weight < 0:
        raise ConfigError(f"--normal_loss_weight={p.normal_loss_weight}: must be >= 0")
    if p.normal_loss_weight > 0 and not p.n2d and cfg.loss.method == "planes":
        raise ConfigError(f"--normal_loss_weight={p.normal_loss_weight}: the normal loss acts "
                          "on plane coefficients and needs --n2d")
    for name in ("felzenszwalb_scale", "slic_compactness", "felzenszwalb_min_size",
                 "slic_segments"):
        if getattr(p, name) <= 0:
            raise ConfigError(f"--{name}={getattr(p, name)}: must be positive")
    for name in ("felzenszwalb_sigma", "slic_sigma", "binary_join_threshold"):
        if getattr(p, name) < 0:
            raise ConfigError(f"--{name}={getattr(p, name)}: must be >= 0")


def _validate_vdn(cfg: Config):
    v = cfg.vdn
    if v.num_samples < 1:
        raise ConfigError(f"--num_samples={v.num_samples}: must be >= 1")
    if v.num_test_samples < 2:
        raise ConfigError(f"--num_test_samples={v.num_test_samples}: must be >= 2 (a sample "
                          "variance)")
    if v.prior not in ("vamp", "fixed"):
        raise ConfigError(f"--prior={v.prior}: must be vamp or fixed")
    if v.prior == "vamp" and v.num_pseudo_inputs < 1:
        raise ConfigError(f"--num_pseudo_inputs={v.num_pseudo_inputs}: the VampPrior needs >= 1")
    if v.kl_weight < 0:
        raise ConfigError(f"--kl_weight={v.kl_weight}: must be >= 0")
    if v.sample_batch < 0:
        raise ConfigError(f"--sample_batch={v.sample_batch}: must be >= 0 (0 = all samples)")
    if not 1e-6 <= v.scale_init <= 3.0:
        raise ConfigError(f"--scale_init={v.scale_init}: must be inside the scale clip "
                          "[1e-6, 3]")
    if v.scale_gain <= 0:
        raise ConfigError(f"--scale_gain={v.scale_gain}: must be positive")
    if v.num_bins < 2:
        raise ConfigError(f"--num_bins={v.num_bins}: must be >= 2")
    if cfg.loss.method == "self_teaching" and not v.teacher_checkpoint:
        raise ConfigError("--teacher_checkpoint=: --method=self_teaching needs a trained "
                          "Monodepth2 run directory")


def _validate_scale(cfg: Config):
    s = cfg.scale
    for name in ("velocity_weight", "gps_weight", "velocity_warmup_weight",
                 "velocity_warmup_epochs"):
        if getattr(s, name) < 0:
            raise ConfigError(f"--{name}={getattr(s, name)}: must be >= 0")
    if s.velocity_warmup_epochs > 0 and s.velocity_weight <= 0:
        raise ConfigError(f"--velocity_warmup_epochs={s.velocity_warmup_epochs}: needs "
                          "--velocity_weight > 0 (the weight after the warm-up)")
    if s.gps_weight_schedule not in ("constant", "g2s_epoch"):
        raise ConfigError(f"--gps_weight_schedule={s.gps_weight_schedule}: constant or g2s_epoch")
    if s.gps_weight > 0 and cfg.data.dataset == "kitti_odom":
        raise ConfigError(f"--gps_weight={s.gps_weight}: KITTI odometry has no GPS (use "
                          "--velocity_weight, whose speed comes from the odometry poses)")


def _validate_multiframe(cfg: Config):
    mf = cfg.multiframe
    if mf.num_depth_bins < 2:
        raise ConfigError(f"--num_depth_bins={mf.num_depth_bins}: must be >= 2")
    if mf.hypotheses_per_step < 0:
        raise ConfigError(f"--hypotheses_per_step={mf.hypotheses_per_step}: must be >= 0 "
                          "(0: all hypotheses in one vmap)")
    if mf.matching_border < 0:
        raise ConfigError(f"--matching_border={mf.matching_border}: must be >= 0")
    if not 0.0 <= mf.depth_bin_momentum < 1.0:
        raise ConfigError(f"--depth_bin_momentum={mf.depth_bin_momentum}: must be in [0, 1)")
    if not 0.0 < mf.min_depth_bin_init < mf.max_depth_bin_init:
        raise ConfigError(f"--min_depth_bin_init={mf.min_depth_bin_init} "
                          f"--max_depth_bin_init={mf.max_depth_bin_init}: need 0 < min < max")
    for name in ("static_camera_prob", "missing_frame_prob"):
        if not 0.0 <= getattr(mf, name) <= 1.0:
            raise ConfigError(f"--{name}={getattr(mf, name)}: must be in [0, 1]")
    if mf.static_camera_prob + mf.missing_frame_prob > 1.0:
        raise ConfigError(f"--static_camera_prob={mf.static_camera_prob} + --missing_frame_prob="
                          f"{mf.missing_frame_prob}: the two augmentations exclude each other, "
                          "their probabilities must sum to <= 1")
    if mf.freeze_teacher_epoch < 0:
        raise ConfigError(f"--freeze_teacher_epoch={mf.freeze_teacher_epoch}: must be >= 0")
    if mf.consistency_weight < 0:
        raise ConfigError(f"--consistency_weight={mf.consistency_weight}: must be >= 0")
    if cfg.loss.method == "manydepth" and -1 not in cfg.data.frame_ids:
        raise ConfigError(f"--frame_ids={','.join(map(str, cfg.data.frame_ids))}: "
                          "--method=manydepth needs frame -1 (the cost volume's lookup frame)")


# ----------------------------------------------------------------------------- files

SYNTHETIC_DATASETS = ("synthetic", "synthetic_scannet")   # generated into --data_path


def check_files(cfg: Config) -> Config:
    """Checks every file and folder a flag names, before any work (no data read, no state
    built); each error names the flag. Kept apart from `validate`, which is pure and also
    checks the saved config of a run whose data have moved since.

    --data_path must be a folder (synthetic datasets: absent is fine, it is generated);
    --train_split_file / --val_split_file readable non-empty files; --weights_init a file or
    a converted model folder (not needed by --resume); --teacher_checkpoint a run or
    checkpoint folder (--method=self_teaching); --run_dir writable.
    """
    d = cfg.data
    if d.dataset in SYNTHETIC_DATASETS:
        if os.path.exists(d.data_path) and not os.path.isdir(d.data_path):
            raise ConfigError(f"--data_path={d.data_path}: is a file; --dataset={d.dataset} "
                              "generates its data into a folder")
    elif not os.path.isdir(d.data_path):
        hint = (" (--dataset=synthetic_scannet generates indoor scenes in this layout)"
                if d.dataset == "scannet" else "")
        raise ConfigError(f"--data_path={d.data_path}: no such directory{hint}")
    for name in ("train_split_file", "val_split_file"):
        _require_text_file(name, getattr(d, name))
    init = cfg.model.weights_init
    if init and not cfg.run.resume and not os.path.exists(init):
        raise ConfigError(
            f"--weights_init={init}: no such file. Convert ImageNet weights you have with "
            "`python bin/convert_weights.py --input resnet18-f37072fd.pth --output "
            f"{init}` (nothing is downloaded), or pass --weights_init= to train from scratch")
    if init and not cfg.run.resume and os.path.isfile(init) and not os.access(init, os.R_OK):
        raise ConfigError(f"--weights_init={init}: not readable")
    teacher = cfg.vdn.teacher_checkpoint
    if cfg.loss.method == "self_teaching" and not os.path.isdir(teacher):
        raise ConfigError(f"--teacher_checkpoint={teacher}: no such folder; --method="
                          "self_teaching needs a trained Monodepth2 run directory or "
                          "checkpoint folder")
    require_writable("run_dir", cfg.run.run_dir, is_dir=True)
    return cfg


def _require_text_file(flag: str, path: str) -> None:
    if not path:
        return
    if not os.path.isfile(path):
        raise ConfigError(f"--{flag}={path}: no such file")
    try:
        with open(path, "rb") as fh:
            empty = not fh.read(1)
    except OSError as err:
        raise ConfigError(f"--{flag}={path}: cannot read ({err.strerror})") from None
    if empty:
        raise ConfigError(f"--{flag}={path}: the file is empty (one '<folder> <frame> <l|r>' "
                          "line per sample expected)")


def require_writable(flag: str, path: str, is_dir: bool = False) -> None:
    """ConfigError naming --flag when `path` (a file, or with is_dir a folder) could not be
    written. Probes with a temporary file in the nearest existing folder, which leaves
    nothing behind (os.access is unreliable for root and on network file systems)."""
    if not path:
        return
    if not is_dir and os.path.isdir(path):
        raise ConfigError(f"--{flag}={path}: is a folder, expected a file name")
    folder = os.path.abspath(path if is_dir else os.path.dirname(os.path.abspath(path)))
    probe = folder
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise ConfigError(f"--{flag}={path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as err:
        raise ConfigError(f"--{flag}={path}: cannot write in {probe} "
                          f"({err.strerror or err})") from None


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

