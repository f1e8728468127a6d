"""Photometric terms of Monodepth2: SSIM, reprojection error, min-reprojection with automasking,
edge-aware smoothness. NHWC, images float32 in [0, 1]; pure jnp (jit / vmap / grad).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _box3(padded):
    """3x3 mean of a (B, H+2, W+2, C) array -> (B, H, W, C), as two shifted-slice sums
    (separable: 4 adds per pixel instead of 8)."""
    rows = padded[:, :-2] + padded[:, 1:-1] + padded[:, 2:]
    cols = rows[:, :, :-2] + rows[:, :, 1:-1] + rows[:, :, 2:]
    return cols * (1.0 / 9.0)


def ssim(x, y):
    """Per-pixel SSIM index of Monodepth2's photometric loss.

    x, y: (B, H, W, C), H, W >= 2. Each input is reflection-padded by one pixel (PyTorch's
    ReflectionPad2d = numpy mode "reflect": the edge pixel is not repeated), the statistics
    are 3x3 box means, variances are biased (E[x^2] - mu^2, not clipped), C1 = 0.01^2,
    C2 = 0.03^2. Returns the SSIM map (B, H, W, C), 1 where x == y.
    """
    if x.shape != y.shape or x.ndim != 4:
        raise ValueError(f"ssim: x and y must be equal (B, H, W, C) shapes, got {x.shape}, "
                         f"{y.shape}")
    pad = ((0, 0), (1, 1), (1, 1), (0, 0))
    xp = jnp.pad(x, pad, mode="reflect")
    yp = jnp.pad(y, pad, mode="reflect")
    # Reflection is an index map, so products of padded inputs are padded products.
    # The barrier materialises the five means once: without it XLA fuses each box chain into
    # every use in the SSIM expression and recomputes it (measured 2x slower on CPU, slower
    # than reduce_window).
    mu_x, mu_y, e_xx, e_yy, e_xy = jax.lax.optimization_barrier(
        (_box3(xp), _box3(yp), _box3(xp * xp), _box3(yp * yp), _box3(xp * yp)))
    sigma_x = e_xx - mu_x * mu_x
    sigma_y = e_yy - mu_y * mu_y
    sigma_xy = e_xy - mu_x * mu_y
    num = (2.0 * mu_x * mu_y + SSIM_C1) * (2.0 * sigma_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return num / den


def reprojection_error(pred, target, alpha=0.85):
    """Monodepth2's per-pixel photometric error pe(pred, target).

    pred, target: (B, H, W, C). Returns (B, H, W, 1):
    alpha * mean_c clip((1 - SSIM) / 2, 0, 1) + (1 - alpha) * mean_c |pred - target|.
    """
    l1 = jnp.mean(jnp.abs(pred - target), axis=-1, keepdims=True)
    ssim_loss = jnp.clip((1.0 - ssim(pred, target)) * 0.5, 0.0, 1.0)
    ssim_loss = jnp.mean(ssim_loss, axis=-1, keepdims=True)
    return alpha * ssim_loss + (1.0 - alpha) * l1


def min_reprojection(reprojection, identity=None, key=None, noise=1e-5):
    """Per-pixel minimum reprojection with Monodepth2's automasking.

    reprojection: (B, H, W, S) errors pe(target, warped source s), one channel per source.
    identity:     (B, H, W, S') errors pe(target, unwarped source) or None.
    key:          jax.random key for the tie-breaking noise on the identity terms; None adds
                  no noise (deterministic; an exact tie then goes to the identity term).
    noise:        standard deviation of that noise (Monodepth2: 1e-5).
    Returns (per_pixel_min (B, H, W, 1), automask (B, H, W, 1) float32), where the minimum
    is over the concatenation [identity + noise, reprojection] and automask = 1 where a
    reprojection term is the minimum. With identity None the minimum is over reprojection
    alone and automask is all ones.

    The loss is `per_pixel_min.mean()` over ALL pixels (Monodepth2's denominator): masked
    pixels contribute an identity error with no depth gradient but still count. ManyDepth
    instead normalises by the mask sum; jaxdepth follows Monodepth2.
    """
    if identity is None:
        per_pixel = jnp.min(reprojection, axis=-1, keepdims=True)
        return per_pixel, jnp.ones(per_pixel.shape, jnp.float32)
    if key is not None:
        identity = identity + noise * jax.random.normal(key, identity.shape, identity.dtype)
    combined = jnp.concatenate([identity, reprojection], axis=-1)
    per_pixel = jnp.min(combined, axis=-1, keepdims=True)
    winner = jnp.argmin(combined, axis=-1)[..., None]
    automask = (winner >= identity.shape[-1]).astype(jnp.float32)
    return per_pixel, automask


def normalize_disparity(disp):
    """disp / (mean over H, W + 1e-7), the input of Monodepth2's smoothness term.

    disp: (B, H, W, 1). The 1e-7 keeps an all-zero map finite. Returns (B, H, W, 1).
    """
    return disp / (jnp.mean(disp, axis=(1, 2), keepdims=True) + 1e-7)


def smoothness(disp, image):
    """Edge-aware first-order smoothness (Monodepth2 Eq. 3) on the disparity as given.

    disp: (B, H, W, 1) (callers pass `normalize_disparity(sigmoid_disp)`); image: (B, H, W, 3)
    at the same resolution. Forward differences; the x and y means are over their own,
    differently sized arrays. Returns a scalar:
    mean(|dx d| exp(-mean_c |dx I|)) + mean(|dy d| exp(-mean_c |dy I|)).
    """
    if disp.shape[:3] != image.shape[:3]:
        raise ValueError(f"smoothness: disp {disp.shape} and image {image.shape} must share "
                         "(B, H, W)")
    dx_d = jnp.abs(disp[:, :, 1:] - disp[:, :, :-1])
    dy_d = jnp.abs(disp[:, 1:] - disp[:, :-1])
    dx_i = jnp.mean(jnp.abs(image[:, :, 1:] - image[:, :, :-1]), axis=-1, keepdims=True)
    dy_i = jnp.mean(jnp.abs(image[:, 1:] - image[:, :-1]), axis=-1, keepdims=True)
    return jnp.mean(dx_d * jnp.exp(-dx_i)) + jnp.mean(dy_d * jnp.exp(-dy_i))
