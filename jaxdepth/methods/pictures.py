"""The colour map of jaxdepth's pictures: a method's training previews (`Method.visualize`)
and the maps `bin/infer.py` writes. numpy and matplotlib only."""
from __future__ import annotations

import numpy as np
from matplotlib import colormaps


def colormap(x: np.ndarray, vmin=None, vmax=None, name: str = "magma") -> np.ndarray:
    """(H, W) values -> (H, W, 3) uint8 colours; range from the 5th / 95th percentiles
    by default (Monodepth2's disparity previews use the 95th percentile as vmax)."""
    x = np.asarray(x, np.float64)
    finite = np.isfinite(x)
    vals = x[finite] if finite.any() else np.zeros(1)
    lo = np.percentile(vals, 5) if vmin is None else vmin
    hi = np.percentile(vals, 95) if vmax is None else vmax
    t = np.clip((np.where(finite, x, lo) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return (colormaps[name](t)[..., :3] * 255).astype(np.uint8)
