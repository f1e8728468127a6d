"""3D reconstruction: TSDF fusion and meshing (`tsdf`), cloud-to-mesh metrics (`metrics`).

The names are re-exported flat and resolved lazily, so `jaxdepth.recon.metrics` (numpy and
scipy only) can be used without importing jax.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "tsdf": ("fuse", "tsdf_integrate", "extract_mesh", "grid_spec", "TSDFVolume"),
    "metrics": ("mesh_prf", "accuracy", "point_to_mesh_distance", "point_triangle_distance",
                "TriangleIndex"),
}
_OWNER = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_OWNER)


def __getattr__(name):
    if name in _OWNER:
        value = getattr(importlib.import_module(f"jaxdepth.recon.{_OWNER[name]}"), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'jaxdepth.recon' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
