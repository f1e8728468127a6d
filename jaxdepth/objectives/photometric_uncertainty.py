"""Photometric-uncertainty baseline (VDN Eq. 3; D3VO; Poggi et al.'s "Log"): a learned
per-pixel scale on Monodepth2's photometric error.

The network is VDN's (location + second decoder) with the second head read as
s = log sigma_hat (linear, clipped to [LOG_SCALE_MIN, LOG_SCALE_MAX]). With the per-pixel
photometric error e (Monodepth2's minimum reprojection with automasking) the likelihood of
Eq. 3, p(I_t | D_t) = exp(-e / sigma_hat) / sigma_hat, gives the per-pixel loss

    nll(e, s) = e * exp(-s) + s                      (= e / sigma_hat + log sigma_hat)

averaged over all pixels at every scale (the scale's s upsampled to full resolution like its
disparity), plus Monodepth2's smoothness, and averaged over scales. The optimum is
sigma_hat = e: sigma_hat estimates the photometric error, not the depth error (VDN §3.1).
Uncertainty at test time: sigma_hat at scale 0.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from jaxdepth import geometry, photometric
from jaxdepth.objectives import monodepth2 as md2

# Range of the log-scale heads (this baseline and self-teaching): sigma in [1e-5, 10].
# Without a floor e * exp(-s) + s is unbounded below as s -> -inf wherever e = 0 (a static
# source makes the identity error exactly 0), and exp(-s) overflows float32 past s ~ -88.
LOG_SCALE_MIN, LOG_SCALE_MAX = math.log(1e-5), math.log(10.0)


def clip_log_scale(raw):
    """Log-scale head: linear output clipped to [log 1e-5, log 10] (see LOG_SCALE_MIN)."""
    return jnp.clip(raw, LOG_SCALE_MIN, LOG_SCALE_MAX)


def scaled_error_nll(error, log_scale):
    """Per-pixel negative log of VDN Eq. 3 (without its constant): e exp(-s) + s.

    error: (...,) photometric errors, clipped at 0 first (the identity error plus Monodepth2's
    tie-breaking noise can be slightly negative, and a negative error would reward s -> -inf);
    log_scale: broadcastable to error. Returns error's shape.
    """
    return jnp.maximum(error, 0.0) * jnp.exp(-log_scale) + log_scale


def photometric_uncertainty_loss(outputs, batch, key, *, frame_ids, scales, min_depth=0.1,
                                 max_depth=100.0, ssim_alpha=0.85, disparity_smoothness=1e-3,
                                 automask=True, identity_noise=1e-5,
                                 sampling=geometry.sample_at_centers,
                                 pose_fn=md2.predicted_poses):
    """outputs: `vdn.VDNOutputs` with `scales` = log sigma_hat; sampling: where the warps read
    (`geometry.SAMPLING`); pose_fn: the source poses (`monodepth2.POSE_SOURCES`: the pose
    network's or batch.poses_gt). Returns (loss, aux scalars)."""
    images = batch.images
    _, _, height, width, _ = images.shape
    T = pose_fn(outputs, batch, frame_ids)
    identity = md2.identity_errors(images, ssim_alpha) if automask else None
    photo_terms, nll_terms, smooth_terms = [], [], []
    total = 0.0
    for s, disp_s, log_scale_s in zip(scales, outputs.disps, outputs.scales):
        _, depth = geometry.disp_to_depth(md2.upsample_to(disp_s, height, width), min_depth,
                                          max_depth)
        reproj = md2.reprojection_errors(images, depth, batch.K, T, ssim_alpha, sampling)
        nkey = jax.random.fold_in(key, s) if automask else None
        per_pixel, _ = photometric.min_reprojection(reproj, identity, nkey, identity_noise)
        nll = jnp.mean(scaled_error_nll(per_pixel, md2.upsample_to(log_scale_s, height, width)))
        smooth = photometric.smoothness(photometric.normalize_disparity(disp_s),
                                        md2.scale_image(batch, s))
        total = total + nll + disparity_smoothness * smooth / (2 ** s)
        photo_terms.append(jnp.mean(per_pixel))
        nll_terms.append(nll)
        smooth_terms.append(smooth)
    loss = total / len(scales)
    aux = {"photometric": jnp.mean(jnp.stack(photo_terms)),
           "nll": jnp.mean(jnp.stack(nll_terms)),
           "smoothness": jnp.mean(jnp.stack(smooth_terms)),
           "mean_log_scale": jnp.mean(outputs.scales[0]),
           "translation_norm": md2.translation_norm(T)}
    return loss, aux


def make_objective(cfg):
    """Binds the config once."""
    return functools.partial(photometric_uncertainty_loss, **md2.loss_settings(cfg),
                             pose_fn=md2.POSE_SOURCES[cfg.model.pose_source])
