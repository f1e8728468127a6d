"""Sparsification curves, AUSE and AURG for depth uncertainty (as mono-uncertainty's
evaluate.py), in numpy.

The protocol of Poggi et al. (CVPR 2020) as their evaluation computes it, one image at a
time and then averaged over images:
- step t = 0 .. 49 keeps the pixels whose uncertainty is <= the (100 - 2t)-th percentile
  (numpy's linear interpolation; pixels tied with the threshold are kept), i.e. removes the
  2t % most uncertain, and evaluates the metric on the kept pixels; a 51st point 0 is
  appended at fraction removed 1.0;
- the oracle curve does the same ranking pixels by their own error (abs-rel error, squared
  error, max(gt / pred, pred / gt) for abs_rel / rmse / a1);
- areas are trapezoids on x = 0, 0.02, ..., 1.0, not normalised:
  AUSE = area(curve) - area(oracle), AURG = metric on all pixels - area(curve).
"a1" is evaluated as its complement, the fraction with max(gt / pred, pred / gt) >= 1.25,
so that lower is better for all three. Because of the appended 0, a random ranking scores
AURG ~ +1 % of the full-image metric, not 0 (the same convention as the published numbers).
"""
from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

METRICS = ("abs_rel", "rmse", "a1")
NUM_STEPS = 50
FRACTIONS = np.arange(NUM_STEPS + 1) / NUM_STEPS  # fraction of pixels removed, x of the curves


def pixel_errors(gt, pred, metric):
    """Per-pixel error that `metric` averages; it also ranks the oracle. (N,) -> (N,)."""
    if metric == "abs_rel":
        return np.abs(gt - pred) / gt
    if metric == "rmse":
        return (gt - pred) ** 2
    if metric == "a1":
        return np.maximum(gt / pred, pred / gt)
    raise ValueError(f"sparsification: metric must be one of {METRICS}, got {metric!r}")


def _reduce(err, metric):
    """Metric of a pixel subset from its per-pixel errors (RMSE = sqrt of the mean)."""
    if metric == "rmse":
        return float(np.sqrt(np.mean(err)))
    if metric == "a1":
        return float(np.mean(err >= 1.25))
    return float(np.mean(err))


def _area(curve):
    """Trapezoidal area of a 51-point curve over FRACTIONS."""
    return float(np.sum((curve[1:] + curve[:-1]) * np.diff(FRACTIONS)) / 2.0)


def _curve(ranking, err, metric):
    """Remove 0, 2, ..., 98 % of the pixels, highest `ranking` first; then the final 0."""
    # Negate so the most uncertain pixels sit at the low percentiles; keeping >= threshold
    # then reproduces the reference's handling of ties with the threshold exactly.
    neg = -ranking
    thresholds = np.percentile(neg, 100.0 / NUM_STEPS * np.arange(NUM_STEPS))
    points = [_reduce(err[neg >= thr], metric) for thr in thresholds]
    return np.array(points + [0.0])


def _check_inputs(gt, pred, uncertainty):
    arrays = {}
    for name, value in (("gt", gt), ("pred", pred), ("uncertainty", uncertainty)):
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim != 1:
            raise ValueError(f"sparsification: {name} must be 1-D (the valid pixels of one "
                             f"image), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"sparsification: {name} has non-finite values (mask them first)")
        arrays[name] = arr
    sizes = {name: arr.size for name, arr in arrays.items()}
    if len(set(sizes.values())) != 1 or sizes["gt"] == 0:
        raise ValueError(f"sparsification: gt, pred, uncertainty need the same non-zero "
                         f"length, got {sizes}")
    for name in ("gt", "pred"):
        if not np.all(arrays[name] > 0):
            raise ValueError(f"sparsification: {name} must be > 0 (mask invalid pixels first)")
    return arrays["gt"], arrays["pred"], arrays["uncertainty"]


def sparsification(gt, pred, uncertainty, metric):
    """Sparsification of one image.

    gt, pred: (N,) positive depths of the valid pixels; uncertainty: (N,), higher = less
    certain; metric: "abs_rel" | "rmse" | "a1" (evaluated as 1 - a1).
    Returns dict(curve=(51,), oracle=(51,), ause=float, aurg=float).
    """
    gt, pred, uncertainty = _check_inputs(gt, pred, uncertainty)
    err = pixel_errors(gt, pred, metric)
    curve = _curve(uncertainty, err, metric)
    oracle = _curve(err, err, metric)
    area = _area(curve)
    return {"curve": curve, "oracle": oracle, "ause": area - _area(oracle),
            "aurg": _reduce(err, metric) - area}


def sparsification_average(results):
    """Average per-image `sparsification` dicts: mean curves, mean AUSE / AURG."""
    results = list(results)
    if not results:
        raise ValueError("sparsification_average: no per-image results to average")
    return {"curve": np.mean([r["curve"] for r in results], axis=0),
            "oracle": np.mean([r["oracle"] for r in results], axis=0),
            "ause": float(np.mean([r["ause"] for r in results])),
            "aurg": float(np.mean([r["aurg"] for r in results]))}


def plot_sparsification(curves, path, title=None):
    """Write a PNG of sparsification curves; curves: name -> (curve (51,), oracle (51,)).

    Each method's curve is solid and its oracle dashed in the same colour. Uses matplotlib's
    Agg canvas directly, so the global backend is left untouched. Returns path.
    """
    if not curves:
        raise ValueError("plot_sparsification: curves is empty")
    fig = Figure(figsize=(5.0, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for i, (name, (curve, oracle)) in enumerate(curves.items()):
        for values, what in ((curve, "curve"), (oracle, "oracle")):
            values = np.asarray(values, dtype=np.float64)
            if values.shape != FRACTIONS.shape:
                raise ValueError(f"plot_sparsification: {name!r} {what} has shape "
                                 f"{values.shape}, expected {FRACTIONS.shape}")
        ax.plot(FRACTIONS, curve, color=f"C{i}", label=name)
        ax.plot(FRACTIONS, oracle, color=f"C{i}", linestyle="--", label=f"{name} (oracle)")
    ax.set_xlabel("fraction of pixels removed")
    ax.set_ylabel("error on remaining pixels")
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path
