"""jaxdepth: self-supervised monocular depth in JAX.

The pure-jnp core is re-exported flat (`jaxdepth.warp`, `jaxdepth.ssim`, ...). The names are
resolved lazily on first access, so `import jaxdepth.data` (numpy-only loaders, e.g. in
worker processes) does not import jax.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "geometry": ("disp_to_depth", "pose_to_matrix", "pixel_grid", "invert_K", "backproject",
                 "project", "bilinear_sample", "warp"),
    "photometric": ("ssim", "reprojection_error", "min_reprojection", "normalize_disparity",
                    "smoothness"),
    "metrics": ("depth_errors", "garg_crop_mask", "eigen_crop_mask", "valid_depth_mask",
                "median_scale", "evaluate_depth"),
    # truncnorm's sample / log_prob / mean ... are too generic to stand alone at the top
    # level: use `jaxdepth.truncnorm.sample`; only the VDN-specific mode is flat.
    "truncnorm": ("depth_mode",),
    "priors": ("fixed_prior", "fixed_prior_log_prob", "vamp_prior_log_prob", "kl_monte_carlo"),
    "planes": ("plane_to_disparity", "plane_to_depth", "bounded_planes", "segment_mean",
               "normal_loss", "superpixel_mask_binary", "superpixel_mask_continuous",
               "superpixel_smoothness"),
}
_OWNER = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_OWNER)


def __getattr__(name):
    if name in _EXPORTS:  # `jaxdepth.geometry` without an explicit submodule import
        return importlib.import_module(f"jaxdepth.{name}")
    if name in _OWNER:
        value = getattr(importlib.import_module(f"jaxdepth.{_OWNER[name]}"), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'jaxdepth' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
