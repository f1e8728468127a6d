"""The ManyDepth objective (Watson et al., CVPR 2021): ManyDepthOutputs +
batch -> (loss, aux).

    loss = L_teacher + L_multi

* L_teacher: the Monodepth2 loss of the single-frame teacher (`monodepth2_loss`, automask,
  mean over all pixels), with the shared pose network.
* L_multi, per scale s (the multi-frame disparity upsampled to full resolution, as
  Monodepth2), averaged over scales:
    - consistency: |D_s - stop_gradient(D_teacher,s)| on the consistency mask M, averaged over
      all pixels (the reference's mean, not normalised by the mask); M = pixels where the
      cost volume's argmin depth and the teacher's scale-0 depth differ by >= 100 %
      relative in either direction (max / min >= 2), or the cost volume is not
      fully observed, or the sample's lookup frame was augmented (static camera / missing
      frame);
    - reprojection: the per-pixel minimum over the sources' reprojection errors on the
      complement of M (no identity automask there: the consistency mask replaces it),
      normalised by the mask sum (ManyDepth's denominator, sum(L m) / (sum(m) + 1e-7));
    - edge-aware smoothness, as Monodepth2, weight disparity_smoothness / 2^s.
  The poses in L_multi's warp are the pose network's as constants (stop_gradient; the
  reference detaches them there), so the pose network learns from the teacher's loss only;
  `multi_pose_gradient=True` lets L_multi train it too (from random weights that pulls the
  shared pose's scale down before the teacher has learnt it: teacher abs_rel 0.448).
  The 1/4-resolution masks are brought to full resolution by nearest-neighbour repetition.
"""
from __future__ import annotations

from functools import partial
from typing import Sequence

import jax
import jax.numpy as jnp

from jaxdepth import geometry, photometric
from jaxdepth.models.outputs import DepthPoseOutputs
from jaxdepth.objectives import monodepth2 as md2

# ManyDepth: mask-normalised means divide by (sum of the mask + 1e-7).
MASK_EPS = 1e-7
# Depths more than this factor apart (either way) mark the cost volume as untrusted.
DISAGREEMENT_RATIO = 2.0


def upsample_nearest(x, height, width):
    """(B, h, w, C) -> (B, height, width, C) by repetition; height / h and width / w must be
    integers (the cost volume's 1/4 resolution of a multiple-of-32 image)."""
    fy, fx = height // x.shape[1], width // x.shape[2]
    if fy * x.shape[1] != height or fx * x.shape[2] != width:
        raise ValueError(f"upsample_nearest: {x.shape[1:3]} does not divide ({height}, {width})")
    return jnp.repeat(jnp.repeat(x, fy, axis=1), fx, axis=2)


def consistency_mask(argmin_depth, teacher_depth, observed, augmented):
    """Where the multi-frame depth is pulled to the teacher instead of the photometric loss.

    argmin_depth, teacher_depth: (B, H, W, 1) positive depths; observed: (B, H, W, 1) in
    {0, 1}; augmented: (B,) in {0, 1}. Returns (B, H, W, 1) float32 in {0, 1}: 1 where
    max(a, t) / min(a, t) >= 2, or not observed, or the sample is augmented. The ratio is
    tested as a product (no division by a tiny depth).
    """
    lo = jnp.minimum(argmin_depth, teacher_depth)
    hi = jnp.maximum(argmin_depth, teacher_depth)
    disagree = hi >= DISAGREEMENT_RATIO * lo
    aug = augmented.astype(bool)[:, None, None, None]
    return (disagree | (observed < 0.5) | aug).astype(jnp.float32)


def masked_mean(values, mask):
    """sum(values * mask) / (sum(mask) + 1e-7); 0 (not NaN) for an empty mask."""
    return jnp.sum(values * mask) / (jnp.sum(mask) + MASK_EPS)


def multi_frame_terms(disps, teacher_disps, mask, batch, T, *, scales, min_depth, max_depth,
                      ssim_alpha, disparity_smoothness):
    """The multi-frame branch's loss and its per-scale terms.

    disps, teacher_disps: tuples over scales of (B, h_s, w_s, 1) sigmoid disparity;
    mask: (B, H, W, 1) consistency mask; T: (B, S, 4, 4) target -> source poses.
    Returns (loss, dict of (num_scales,) arrays: reprojection, consistency, smoothness).
    """
    images = batch.images
    _, _, height, width, _ = images.shape
    trusted = 1.0 - mask
    reproj_terms, cons_terms, smooth_terms = [], [], []
    total = 0.0
    for s, disp_s, tdisp_s in zip(scales, disps, teacher_disps):
        _, depth = geometry.disp_to_depth(md2.upsample_to(disp_s, height, width), min_depth,
                                          max_depth)
        _, tdepth = geometry.disp_to_depth(md2.upsample_to(tdisp_s, height, width), min_depth,
                                           max_depth)
        errs = md2.reprojection_errors(images, depth, batch.K, T, ssim_alpha)
        per_pixel = jnp.min(errs, axis=-1, keepdims=True)
        reproj = masked_mean(per_pixel, trusted)
        cons = jnp.mean(jnp.abs(depth - jax.lax.stop_gradient(tdepth)) * mask)
        smooth = photometric.smoothness(photometric.normalize_disparity(disp_s),
                                        md2.scale_image(batch, s))
        reproj_terms.append(reproj)
        cons_terms.append(cons)
        smooth_terms.append(smooth)
        total = total + reproj + disparity_smoothness * smooth / (2 ** s)
    terms = {"reprojection": jnp.stack(reproj_terms), "consistency": jnp.stack(cons_terms),
             "smoothness": jnp.stack(smooth_terms)}
    return total / len(scales), terms


def manydepth_loss(outputs, batch, key, *, frame_ids: Sequence[int], scales, min_depth=0.1,
                   max_depth=100.0, ssim_alpha=0.85, disparity_smoothness=1e-3, automask=True,
                   identity_noise=1e-5, consistency_weight=1.0, multi_pose_gradient=False):
    """ManyDepth's training loss (module docstring). Returns (loss, aux dict of scalars)."""
    teacher_out = DepthPoseOutputs(outputs.teacher_disps, outputs.axisangle,
                                       outputs.translation)
    teacher_loss, teacher_aux = md2.monodepth2_loss(
        teacher_out, batch, key, frame_ids=frame_ids, scales=scales, min_depth=min_depth,
        max_depth=max_depth, ssim_alpha=ssim_alpha, disparity_smoothness=disparity_smoothness,
        automask=automask, identity_noise=identity_noise)
    _, _, height, width, _ = batch.images.shape
    T = md2.source_poses(outputs.axisangle, outputs.translation, frame_ids)
    mask = multi_frame_mask(outputs, height, width, min_depth, max_depth)
    T_multi = T if multi_pose_gradient else jax.lax.stop_gradient(T)
    multi, terms = multi_frame_terms(outputs.disps, outputs.teacher_disps, mask, batch, T_multi,
                                     scales=scales, min_depth=min_depth, max_depth=max_depth,
                                     ssim_alpha=ssim_alpha,
                                     disparity_smoothness=disparity_smoothness)
    consistency = jnp.mean(terms["consistency"])
    loss = teacher_loss + multi + consistency_weight * consistency
    augmented = (outputs.lookup_mode != 0).astype(jnp.float32)
    aux = {"teacher_loss": teacher_loss, "teacher_photometric": teacher_aux["photometric"],
           "automask_fraction": teacher_aux["automask_fraction"],
           "translation_norm": teacher_aux["translation_norm"],
           "multi_reprojection": jnp.mean(terms["reprojection"]),
           "multi_smoothness": jnp.mean(terms["smoothness"]),
           "consistency": consistency, "consistency_fraction": jnp.mean(mask),
           "augmented_fraction": jnp.mean(augmented),
           "min_depth_bin": outputs.depth_bins[0], "max_depth_bin": outputs.depth_bins[1]}
    return loss, aux


def multi_frame_mask(outputs, height, width, min_depth=0.1, max_depth=100.0):
    """The (B, H, W, 1) consistency mask of `ManyDepthOutputs` at the training size."""
    sig0 = md2.upsample_to(outputs.teacher_disps[0], height, width)
    _, tdepth = geometry.disp_to_depth(jax.lax.stop_gradient(sig0), min_depth, max_depth)
    argmin = upsample_nearest(outputs.argmin_depth, height, width)
    observed = upsample_nearest(outputs.observed, height, width)
    return consistency_mask(argmin, tdepth, observed, outputs.lookup_mode != 0)


def make_objective(cfg):
    """Binds the config once (no option branches inside the loss). ManyDepth's reference
    passes align_corners=True to every grid_sample, so its warps and cost volume always read
    at the projected pixel: only --sampling=centers applies."""
    settings = md2.loss_settings(cfg)
    if settings.pop("sampling") is not geometry.sample_at_centers:
        raise ValueError(f"manydepth: --sampling={cfg.loss.sampling} does not apply (its "
                         "reference samples with align_corners=True); use --sampling=centers")
    return partial(manydepth_loss, **settings,
                   consistency_weight=cfg.multiframe.consistency_weight,
                   multi_pose_gradient=cfg.multiframe.multi_pose_gradient)
