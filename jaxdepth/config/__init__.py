"""Frozen configuration dataclasses: the only form in which the library sees settings.

`Config` has one section per concern (`DataConfig`, ..., `MultiFrameConfig`), each field a
`setting` carrying its default and ``--help`` text, each section's checks beside its fields;
`validate` runs them, `check_files` checks the paths flags name. Tests and research code build
a `Config` directly; `jaxdepth.config.flags` turns absl flags into one (and any dataclass of
`setting` fields, such as a CLI's in `jaxdepth.config.tools`, into flags and back). Nothing
here reads global state.

Modules: `sections` (Config, the data / model / loss / optim / run sections, replace,
validate), `extensions` (the VDN, planes, scale and multi-frame sections), `files`,
`fields` (`setting`), `flags`, `tools`, `monodepth2` (bin/train.py's Monodepth2 flags).
"""
from jaxdepth.config.errors import ConfigError
from jaxdepth.config.extensions import MultiFrameConfig, PlanesConfig, ScaleConfig, VDNConfig
from jaxdepth.config.files import check_files, require_writable
from jaxdepth.config.sections import (DATASETS, GT_POSE_METHODS, METHODS, SAMPLING_MODES,
                                      SCANNET_DATASETS, SYNTHETIC_DATASETS, Config, DataConfig,
                                      LossConfig, ModelConfig, OptimConfig, RunConfig,
                                      lr_boundaries, replace, validate)

__all__ = (
    "Config", "ConfigError", "DataConfig", "ModelConfig", "LossConfig", "OptimConfig",
    "RunConfig", "VDNConfig", "PlanesConfig", "ScaleConfig", "MultiFrameConfig",
    "replace", "validate", "check_files", "require_writable", "lr_boundaries",
    "DATASETS", "SCANNET_DATASETS", "SYNTHETIC_DATASETS", "METHODS", "GT_POSE_METHODS",
    "SAMPLING_MODES",
)
