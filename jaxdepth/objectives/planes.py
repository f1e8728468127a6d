"""The plane-fitting objective (seed 003 Eq. 11): L = mu L_p + lambda L_s + alpha L_n.

* L_p: Monodepth2's photometric term unchanged (full-resolution multi-scale, per-pixel minimum
  reprojection with automasking mu, mean over all pixels), on the disparity each scale
  predicts; with N2D that is the planes' inverse depth n^T K_s^-1 p at the scale's own grid,
  upsampled as Monodepth2 upsamples its sigmoid output.
* L_s, one of (chosen once at set-up, `SMOOTHNESS`):
  'monodepth2' (Eq. 6's edge-aware term), 'binary' (Eq. 7 + 9), 'continuous' (Eq. 8 + 9).
  All three act on Monodepth2's mean-normalised sigmoid disparity at the scale's native
  resolution against the target image and the superpixels at that scale, weight
  lambda / 2^s. (The reference feeds the superpixel terms the raw disparity; without the
  normalisation the term is smallest when all disparities shrink, which Monodepth2's
  normalisation exists to prevent.)
* L_n: the normal loss (Eq. 10, corrected) on each scale's coefficients with that scale's
  superpixels, weight alpha (no 1 / 2^s: the paper gives none). It is applied to the planes
  of the mean-normalised disparity, n / mean(d): the photometric term is blind to the global
  scale of a monocular prediction, and an L1 spread of n shrinks with 1 / scale, so on raw n
  the loss would push every scene towards max_depth (the reason Monodepth2 normalises its
  smoothness). Gradients flow through it; the reference's loss is computed on detached
  NumPy copies and has none.

Total = mean over scales of (L_p,s + lambda L_s,s / 2^s + alpha L_n,s).
"""
from __future__ import annotations

from functools import partial


import jax
import jax.numpy as jnp

from jaxdepth import geometry, photometric, planes
from jaxdepth.models.outputs import PlanesOutputs
from jaxdepth.objectives import monodepth2 as md2


# ----------------------------------------------------------------------------- L_s variants

def monodepth2_smoothness(disp, image, labels):
    """Monodepth2's edge-aware smoothness (seed 003 Eq. 6); the superpixels are unused."""
    del labels
    return photometric.smoothness(photometric.normalize_disparity(disp), image)


def binary_smoothness(disp, image, labels, join_threshold=0.0):
    """Eq. 7 + 9 on the mean-normalised disparity (see `planes.superpixel_mask_binary`)."""
    mx, my = planes.superpixel_mask_binary(labels, image, join_threshold)
    return planes.superpixel_smoothness(photometric.normalize_disparity(disp), mx, my)


def continuous_smoothness(disp, image, labels):
    """Eq. 8 + 9 on the mean-normalised disparity."""
    mx, my = planes.superpixel_mask_continuous(labels, image)
    return planes.superpixel_smoothness(photometric.normalize_disparity(disp), mx, my)


SMOOTHNESS = {"monodepth2": monodepth2_smoothness, "binary": binary_smoothness,
              "continuous": continuous_smoothness}


# ----------------------------------------------------------------------------- L_n

def scale_free_normal_loss(coeffs, disp, labels, *, weight=0.01, kind="l1",
                           num_segments=None):
    """Eq. 10 on the coefficients of the mean-normalised disparity.

    coeffs: (B, h, w, 3); disp: (B, h, w, 1) scaled disparity n^T K^-1 p of those planes;
    labels: (B, h, w). Dividing n by each image's mean disparity makes the term invariant to
    the scene scale; the 1e-7 keeps it finite for a (never reached) zero disparity.
    """
    mean_disp = jnp.mean(disp, axis=(1, 2, 3), keepdims=True)
    return planes.normal_loss(coeffs / (mean_disp + 1e-7), labels, num_segments, weight, kind)


# ----------------------------------------------------------------------------- Eq. 11

def planes_loss(outputs: PlanesOutputs, batch, key, *, frame_ids, scales, smoothness_term,
                normal_term=None, min_depth=0.1, max_depth=100.0, ssim_alpha=0.85,
                disparity_smoothness=1e-3, automask=True, identity_noise=1e-5,
                sampling=geometry.sample_at_centers):
    """The combined loss. smoothness_term(disp, image, labels) and normal_term(coeffs, disp,
    labels) (None: no normal loss) are bound at set-up; sampling: where the warps read
    (`geometry.SAMPLING`). Returns (loss, aux scalars)."""
    images = batch.images
    _, _, height, width, _ = images.shape
    T = md2.source_poses(outputs.axisangle, outputs.translation, frame_ids)
    identity = md2.identity_errors(images, ssim_alpha) if automask else None
    labels = batch.superpixels
    num_segments = height * width  # ids are < H * W at every scale (consecutive at scale 0)
    photo_terms, smooth_terms, normal_terms, mask_fracs = [], [], [], []
    total = 0.0
    for k, (s, disp_s) in enumerate(zip(scales, outputs.disps)):
        _, depth = geometry.disp_to_depth(md2.upsample_to(disp_s, height, width), min_depth,
                                          max_depth)
        reproj = md2.reprojection_errors(images, depth, batch.K, T, ssim_alpha, sampling)
        noise_key = jax.random.fold_in(key, s) if automask else None
        per_pixel, mask = photometric.min_reprojection(reproj, identity, noise_key, identity_noise)
        photo = jnp.mean(per_pixel)
        labels_s = None if labels is None else planes.scale_labels(labels, s)
        smooth = smoothness_term(disp_s, md2.scale_image(batch, s), labels_s)
        term = photo + disparity_smoothness * smooth / (2 ** s)
        if normal_term is not None:
            scaled_disp, _ = geometry.disp_to_depth(disp_s, min_depth, max_depth)
            normal = normal_term(outputs.coeffs[k], scaled_disp, labels_s,
                                 num_segments=num_segments)
            term = term + normal
            normal_terms.append(normal)
        total = total + term
        photo_terms.append(photo)
        smooth_terms.append(smooth)
        mask_fracs.append(jnp.mean(mask))
    loss = total / len(scales)
    aux = md2.scale_summary(photo_terms, smooth_terms, mask_fracs, T)
    if normal_terms:
        aux["normal_loss"] = jnp.mean(jnp.stack(normal_terms))
    if outputs.coeffs:
        aux["coeff_norm"] = jnp.mean(jnp.linalg.norm(outputs.coeffs[0], axis=-1))
    return loss, aux


def make_objective(cfg):
    """Binds the config once: the smoothness variant and the normal loss are chosen here,
    never branched on inside the loss."""
    p = cfg.planes
    smooth = SMOOTHNESS[p.smoothness]
    if p.smoothness == "binary":
        smooth = partial(binary_smoothness, join_threshold=p.binary_join_threshold)
    normal = None
    if p.n2d and p.normal_loss_weight > 0:
        normal = partial(scale_free_normal_loss, weight=p.normal_loss_weight,
                         kind=p.normal_loss_kind)
    return partial(planes_loss, **md2.loss_settings(cfg), smoothness_term=smooth,
                   normal_term=normal)
