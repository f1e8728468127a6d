"""Metric-scale supervision of the pose network: velocity (PackNet) and GPS-to-scale (G2S).

Self-supervision from monocular video fixes depth and pose only up to one common scale
(review §2.1). Both terms pin the length of the *predicted translation* to a measured distance;
the photometric loss then carries that scale into the depth network, which sees no extra input.

* Velocity (Guizilini et al., CVPR 2020; review Eq. 5): per (target, source)
  pair, L_v = | ||t_hat|| - |v| |dt| | with v the target frame's measured speed and dt the time
  between the two frames; mean over pairs and batch; weight 0.1 in PackNet.
* GPS-to-scale (Chawla et al., ICRA 2021; review Eq. 6): per pair the ratio
  s = ||G|| / ||t_hat||, G the displacement between the frames' GPS fixes in a local metric
  frame; L_g2s = (s - 1)^2 summed over the pairs, mean over the batch; optionally weighted by
  exp(epoch - num_epochs + 1) (the reference's schedule). s is also the running scale estimate:
  1 when the pose network is metric.

`with_scale_terms(objective, cfg)` adds the weighted terms to any method's objective whose
network outputs carry the pair translations (`outputs.translation` (B, S, 3), optionally with
`outputs.axisangle`, as `DepthPoseOutputs`). `Method.__init__` applies it once at set-up, so
the terms work with every method without a branch inside its loss.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax.numpy as jnp

from jaxdepth.objectives import monodepth2 as md2

SCHEDULES = ("constant", "g2s_epoch")
# Floor (in metres, inside a smooth norm) of the predicted translation length in the G2S
# ratio: a pose head starting near zero would otherwise make ||G|| / ||t|| and its gradient
# ~ ||G|| / ||t||^2 overflow the global gradient norm in float32.
G2S_MIN_TRANSLATION = 1e-2


def safe_norm(x, eps: float):
    """Euclidean norm over the last axis as sqrt(sum x^2 + eps^2).

    The plain norm's gradient x / ||x|| is 0 / 0 at x = 0 (a zero-initialised pose head); the
    smooth floor keeps it finite and biases a 1 m norm by only eps^2 / 2 metres.
    """
    return jnp.sqrt(jnp.sum(x * x, axis=-1) + eps * eps)


def _pair_translations(translation, name="translation"):
    """(B, S, 3) translations or (B, S, 4, 4) poses -> (B, S, 3)."""
    t = jnp.asarray(translation)
    if t.ndim == 4 and t.shape[-2:] == (4, 4):
        return t[..., :3, 3]
    if t.ndim == 3 and t.shape[-1] == 3:
        return t
    raise ValueError(f"{name}: expected (B, S, 3) translations or (B, S, 4, 4) poses, "
                     f"got shape {t.shape}")


def pair_time_steps(timestamps):
    """(B, F) seconds, target first -> (B, F - 1) |t_f - t_target| of each source frame.

    Hazard: absolute KITTI times (~1.3e9 s since 1970) have a float32 spacing of 128 s, so
    pass them relative to the target (the training datasets do) or in float64.
    """
    ts = jnp.asarray(timestamps)
    if ts.ndim != 2 or ts.shape[1] < 2:
        raise ValueError(f"timestamps: expected (B, F) with F >= 2, got shape {ts.shape}")
    return jnp.abs(ts[:, 1:] - ts[:, :1])


def velocity_loss(translation, speed, timestamps, eps: float = 1e-6):
    """PackNet's velocity supervision (review Eq. 5), mean over pairs and batch.

    translation: (B, S, 3) predicted translation of each (target, source) pair, in frame_ids[1:]
                 order, or the (B, S, 4, 4) target -> source poses (the norm is the same
                 for a pose and its inverse, so either direction may be given).
    speed:       (B,) speed of the target frame in m/s (sign ignored: |v|).
    timestamps:  (B, S + 1) seconds of the target (first) and the S source frames.
    Returns a scalar: mean_{b,s} | ||t_bs|| - |v_b| |dt_bs| |.
    """
    t = _pair_translations(translation)
    speed = jnp.asarray(speed, t.dtype)
    dt = pair_time_steps(timestamps).astype(t.dtype)
    if speed.shape != t.shape[:1]:
        raise ValueError(f"speed: expected shape ({t.shape[0]},), got {speed.shape}")
    if dt.shape != t.shape[:2]:
        raise ValueError(f"timestamps: expected shape ({t.shape[0]}, {t.shape[1] + 1}) "
                         f"(target first), got {jnp.shape(timestamps)}")
    target = jnp.abs(speed)[:, None] * dt
    return jnp.mean(jnp.abs(safe_norm(t, eps) - target))


def gps_distances(gps, drop_altitude: bool = False):
    """(B, S + 1, 3) local metric positions (east, north, up), target first -> (B, S)
    distances between the target's and each source's fix (east / north only with
    drop_altitude)."""
    g = jnp.asarray(gps)
    if g.ndim != 3 or g.shape[-1] != 3 or g.shape[1] < 2:
        raise ValueError(f"gps: expected (B, F, 3) with F >= 2, got shape {g.shape}")
    d = g[:, 1:] - g[:, :1]
    if drop_altitude:
        d = d[..., :2]
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def gps_scale_ratios(translation, gps, drop_altitude: bool = False,
                     eps: float = G2S_MIN_TRANSLATION):
    """G2S's per-pair scale s = ||G|| / ||t_hat||: (B, S).

    translation: (B, S, 3) or (B, S, 4, 4) as in `velocity_loss`; with drop_altitude only the
                 camera x and z components count (camera y points down, i.e. altitude),
                 matched by the east / north GPS distance.
    gps:         (B, S + 1, 3) positions in a local metric frame, target first.
    eps:         smooth floor of ||t_hat|| in metres (see `G2S_MIN_TRANSLATION`).
    """
    t = _pair_translations(translation)
    dist = gps_distances(gps, drop_altitude).astype(t.dtype)
    if dist.shape != t.shape[:2]:
        raise ValueError(f"gps: expected shape ({t.shape[0]}, {t.shape[1] + 1}, 3) "
                         f"(target first), got {jnp.shape(gps)}")
    if drop_altitude:
        t = t[..., ::2]
    return dist / safe_norm(t, eps)


def gps_to_scale_loss(translation, gps, drop_altitude: bool = False,
                      eps: float = G2S_MIN_TRANSLATION):
    """GPS-to-scale loss (review Eq. 6): mean over the batch of sum over pairs (s - 1)^2 with
    s = `gps_scale_ratios(translation, gps, drop_altitude, eps)`. Returns a scalar."""
    s = gps_scale_ratios(translation, gps, drop_altitude, eps)
    return jnp.mean(jnp.sum((s - 1.0) ** 2, axis=1))


def g2s_epoch_weight(epoch, num_epochs: int):
    """The reference's dynamic G2S weight exp(epoch - num_epochs + 1), epoch 0-based: ~e^-19
    in the first of 20 epochs, 1 in the last."""
    return jnp.exp(jnp.asarray(epoch, jnp.float32) - num_epochs + 1.0)


def pair_translations(outputs, frame_ids: Sequence[int]):
    """Network outputs -> (B, S, 3) translations of the target -> source transforms.

    With `outputs.axisangle` the frames before the target are inverted as in the photometric
    loss (their pose is predicted from the temporally ordered pair), which matters for the
    per-component G2S option; the norms equal those of `outputs.translation` either way.
    """
    t = getattr(outputs, "translation", None)
    if t is None:
        raise TypeError(f"scale terms need network outputs with a `translation` field "
                        f"(B, S, 3); got {type(outputs).__name__}")
    axisangle = getattr(outputs, "axisangle", None)
    if axisangle is None:
        return t
    return md2.source_poses(axisangle, t, frame_ids)[..., :3, 3]


def _require(batch, fields, flag):
    missing = [f for f in fields if getattr(batch, f, None) is None]
    if missing:
        raise ValueError(f"--{flag}: the batch has no {', '.join(missing)} (a dataset with "
                         "oxts data, loaded with load_oxts=True, provides them)")


def velocity_term(weight: float, warmup_epochs: int = 0, warmup_weight: float = 0.0):
    """(translations (B, S, 3), batch, epoch) -> (w * L_v, aux with 'velocity_weight');
    w = warmup_weight in epochs < warmup_epochs, then weight (`epoch` is required when
    warmup_epochs > 0)."""
    def weight_at(epoch):
        if warmup_epochs <= 0:
            return jnp.asarray(weight, jnp.float32)
        if epoch is None:
            raise ValueError("--velocity_warmup_epochs: the objective was called without "
                             "`epoch`")
        return jnp.where(jnp.asarray(epoch) < warmup_epochs, jnp.float32(warmup_weight),
                         jnp.float32(weight))

    def term(t, batch, epoch):
        _require(batch, ("speed", "timestamps"), "velocity_weight")
        lv = velocity_loss(t, batch.speed, batch.timestamps)
        w = weight_at(epoch)
        return w * lv, {"velocity_loss": lv, "velocity_weight": w}

    return term


def gps_term(weight: float, schedule: str = "constant", num_epochs: int = 20,
             drop_altitude: bool = False):
    """(translations (B, S, 3), batch, epoch) -> (w * L_g2s, aux with the running scale
    estimate 'gps_scale' = mean ||G|| / ||t_hat||); w = weight, times `g2s_epoch_weight`
    with schedule 'g2s_epoch' (then `epoch` is required)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"--gps_weight_schedule={schedule}: expected one of "
                         f"{', '.join(SCHEDULES)}")

    def constant(epoch):
        return jnp.asarray(weight, jnp.float32)

    def by_epoch(epoch):
        if epoch is None:
            raise ValueError("--gps_weight_schedule=g2s_epoch: the objective was called "
                             "without `epoch`")
        return weight * g2s_epoch_weight(epoch, num_epochs)

    weight_at = constant if schedule == "constant" else by_epoch

    def term(t, batch, epoch):
        _require(batch, ("gps",), "gps_weight")
        ratios = gps_scale_ratios(t, batch.gps, drop_altitude)
        lg = jnp.mean(jnp.sum((ratios - 1.0) ** 2, axis=1))
        w = weight_at(epoch)
        return w * lg, {"gps_loss": lg, "gps_scale": jnp.mean(ratios), "gps_weight": w}

    return term


def with_scale_terms(objective: Callable, cfg) -> Callable:
    """`objective` plus the enabled scale terms (itself when cfg.scale enables none).

    objective(outputs, batch, key) -> (loss, aux). The result has the same signature plus an
    optional `epoch` keyword (needed by gps_weight_schedule='g2s_epoch' and by
    velocity_warmup_epochs > 0) and returns
    (loss + velocity_weight * L_v + w_g * L_g2s, aux + {velocity_loss, gps_loss, gps_scale,
    gps_weight}), w_g = gps_weight (times `g2s_epoch_weight` with that schedule). The terms
    are chosen here once, from the config.
    """
    sc = cfg.scale
    terms = []
    if sc.velocity_weight > 0:
        terms.append(velocity_term(sc.velocity_weight, sc.velocity_warmup_epochs,
                                   sc.velocity_warmup_weight))
    if sc.gps_weight > 0:
        terms.append(gps_term(sc.gps_weight, sc.gps_weight_schedule, cfg.optim.num_epochs,
                              sc.gps_drop_altitude))
    if not terms:
        return objective
    frame_ids = tuple(cfg.data.frame_ids)

    def objective_with_scale(outputs, batch, key, epoch=None, **kwargs):
        loss, aux = objective(outputs, batch, key, **kwargs)
        aux = dict(aux)
        t = pair_translations(outputs, frame_ids)
        for term in terms:
            value, extra = term(t, batch, epoch)
            loss = loss + value
            aux.update(extra)
        return loss, aux

    objective_with_scale.base_objective = objective
    objective_with_scale.needs_epoch = (
        (sc.gps_weight > 0 and sc.gps_weight_schedule == "g2s_epoch")
        or (sc.velocity_weight > 0 and sc.velocity_warmup_epochs > 0))
    objective_with_scale.needs_progress = getattr(objective, "needs_progress", False)
    return objective_with_scale
