"""Collapse diagnostics: is the predicted depth constant, or pinned at the depth range's bounds?

From random weights a short run can collapse to one depth everywhere: the sigmoid saturates, the
disparity sits at 1/max_depth or 1/min_depth, the smoothness term goes to 0 and the photometric
loss stops improving, and nothing in the loss curve says so. Two statistics of the scale-0
disparity show it, computed inside the jitted train step from the outputs it already has (no
extra forward pass, no extra transfer: they arrive with the other metrics):

* ``disp_at_min`` / ``disp_at_max``: the fraction of pixels whose disparity lies within
  `BOUND_TOL` (relative) of the lowest / highest disparity, i.e. whose depth is within ~1 % of
  --max_depth / --min_depth;
* ``disp_log_std``: the per-image standard deviation of log(disparity), averaged over the
  batch; it is scale-free (a relative spread) and 0 for a constant map.

`collapse_reason` turns them into a verdict on the host, and `CollapseWatch` into the
lines the training log prints: a warning when a run collapses, a note if it leaves that.
Detection only: the statistics are computed on ``stop_gradient`` values and are not part of
the loss.
"""
from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp

# A pixel is "at a bound" when its disparity is within this fraction of the bound's own value.
# Relative, not a fraction of the range: with 0.1..100 m, 1e-3 of the disparity range already
# reaches from 100 m to 50 m. A trained KITTI model puts the sky at the far bound, so a high
# fraction of such pixels alone is normal; a collapsed one puts (nearly) all pixels there.
BOUND_TOL = 1e-2
# Verdict thresholds: (nearly) every pixel at one bound, or (nearly) no spread. A freshly
# initialised Monodepth2 network (ResNet-18, 64x96 synthetic frames) predicts ~0.5 sigmoid
# disparity with a per-image log-std of 0.017, 17x this threshold; a collapsed one gives 0.
AT_BOUND_FRACTION = 0.95
MIN_LOG_STD = 1e-3

STAT_NAMES = ("disp_at_min", "disp_at_max", "disp_log_std")


def disparity_stats(sigmoid_disp, min_depth: float, max_depth: float,
                    tol: float = BOUND_TOL) -> dict:
    """(B, H, W, 1) sigmoid disparity in [0, 1] -> dict of scalar statistics (`STAT_NAMES`).

    The scaled disparity is min_disp + (max_disp - min_disp) * sigmoid (Monodepth2's
    `disp_to_depth`); its log is finite because min_disp = 1 / max_depth > 0.
    """
    s = sigmoid_disp.astype(jnp.float32)
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    disp = min_disp + (max_disp - min_disp) * s
    log_std = jnp.std(jnp.log(disp), axis=tuple(range(1, s.ndim)))
    return {"disp_at_min": jnp.mean((disp <= min_disp * (1.0 + tol)).astype(jnp.float32)),
            "disp_at_max": jnp.mean((disp >= max_disp * (1.0 - tol)).astype(jnp.float32)),
            "disp_log_std": jnp.mean(log_std)}


def with_disparity_stats(objective: Callable, min_depth: float, max_depth: float) -> Callable:
    """objective(outputs, batch, key, **kw) -> (loss, aux) with `disparity_stats` of
    ``outputs.disps[0]`` (its first channel: the sigmoid disparity, or its expectation for
    the discrete head) added to aux. The loss and its gradient are untouched: the statistics
    read ``stop_gradient`` values. Outputs without ``disps`` get the objective back as is."""

    def wrapped(outputs, batch, key, **kwargs):
        loss, aux = objective(outputs, batch, key, **kwargs)
        disps = getattr(outputs, "disps", None)
        if not disps:
            return loss, aux
        stats = disparity_stats(jax.lax.stop_gradient(disps[0][..., :1]), min_depth, max_depth)
        return loss, {**aux, **stats}

    # make_train_step reads these attributes to pass the epoch / progress on.
    for name in ("needs_epoch", "needs_progress"):
        setattr(wrapped, name, getattr(objective, name, False))
    return wrapped


def collapse_reason(stats: dict) -> Optional[str]:
    """Host-side verdict on fetched `disparity_stats` (floats): a short description of the
    collapse, or None when the prediction looks alive (or the stats are absent)."""
    if not all(k in stats for k in STAT_NAMES):
        return None
    at_min, at_max = float(stats["disp_at_min"]), float(stats["disp_at_max"])
    log_std = float(stats["disp_log_std"])
    if at_min >= AT_BOUND_FRACTION:
        return f"{at_min:.0%} of pixels at the maximum depth (lowest disparity)"
    if at_max >= AT_BOUND_FRACTION:
        return f"{at_max:.0%} of pixels at the minimum depth (highest disparity)"
    if log_std < MIN_LOG_STD:
        return f"constant depth (per-image std of log-disparity {log_std:.2g})"
    return None


def collapse_warning(step: int, reason: str, hint: str = "") -> str:
    """The one line the training loop prints when `collapse_reason` fires (first, or again
    after a `recovery_note`; `CollapseWatch`); `hint`: the method's own sentence
    (`Method.collapse_hint`)."""
    return (f"WARNING: depth collapse at step {step}: {reason}. The network predicts one "
            "depth everywhere, where the photometric loss has almost no gradient to train it: "
            "most such runs stay there (the log says so if this one leaves it). Likely causes: "
            "a too high --learning_rate, training from scratch (no --weights_init: ImageNet "
            "weights avoid it), or the automask from the first step "
            "(--automask_warmup_epochs=N trains the first N epochs without it). The disparity "
            "pictures in tensorboard show it." + (f" {hint}" if hint else ""))


def recovery_note(step: int, since: int, stats: dict) -> str:
    """The line printed when a run warned about by `collapse_warning` (at step `since`) has a
    prediction that looks alive again at `step`."""
    return (f"step {step}: the depth left the collapse warned about at step {since} "
            f"(per-image std of log-disparity {float(stats['disp_log_std']):.2g}, pixels at the "
            f"far / near bound {float(stats['disp_at_min']):.0%} / "
            f"{float(stats['disp_at_max']):.0%}); training goes on from there")


class CollapseWatch:
    """Host-side state of the collapse verdict over a run: `update(step, stats)` -> the line to
    print, or None. The first collapse gives `collapse_warning`; a prediction that looks alive
    again gives `recovery_note`; a later collapse warns again. A verdict that does not change
    prints nothing, so a run that stays collapsed warns once."""

    def __init__(self, hint: str = ""):
        self.hint = hint
        self.since: Optional[int] = None   # step of the warning while collapsed, else None

    @property
    def collapsed(self) -> bool:
        return self.since is not None

    def update(self, step: int, stats: dict) -> Optional[str]:
        if not all(k in stats for k in STAT_NAMES):
            return None
        reason = collapse_reason(stats)
        if reason is not None and self.since is None:
            self.since = step
            return collapse_warning(step, reason, self.hint)
        if reason is None and self.since is not None:
            since, self.since = self.since, None
            return recovery_note(step, since, stats)
        return None
