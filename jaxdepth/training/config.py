"""Frozen configuration dataclasses: the only form in which the library sees settings.

`jaxdepth.training.flags` turns absl flags into a `Config`; tests and research code build one
directly. Nothing below reads global state.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field


class ConfigError(ValueError):
    """A setting is invalid; the message names the flag (``--name``)."""


@dataclass(frozen=True)
class DataConfig:
    dataset: str = "kitti"             # kitti | kitti_odom | synthetic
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


@dataclass(frozen=True)
class LossConfig:
    method: str = "monodepth2"
    ssim_alpha: float = 0.85           # 0 disables SSIM (Monodepth2's --no_ssim)
    disparity_smoothness: float = 1e-3
    automask: bool = True
    identity_noise: float = 1e-5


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


@dataclass(frozen=True)
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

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

        return Config(data=build(DataConfig, d.get("data", {})),
                      model=build(ModelConfig, d.get("model", {})),
                      loss=build(LossConfig, d.get("loss", {})),
                      optim=build(OptimConfig, d.get("optim", {})),
                      run=build(RunConfig, d.get("run", {})))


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
    if m.num_layers not in (18, 34, 50) or m.pose_num_layers not in (18, 34, 50):
        raise ConfigError(f"--num_layers={m.num_layers}: must be 18, 34 or 50")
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
    return cfg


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

