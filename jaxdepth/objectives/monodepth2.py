"""The Monodepth2 objective: network outputs + batch -> (loss, aux).

Godard et al., "Digging into self-supervised monocular depth estimation" (ICCV 2019), as
its reference code (trainer.py, layers.py) computes it:

* full-resolution multi-scale: each decoder scale's sigmoid disparity is bilinearly upsampled
  (half-pixel centres, PyTorch's align_corners=False) to the training size, converted to depth
  and used to warp the scale-0 source frames;
* per-pixel minimum over the reprojection errors of all sources and, with automasking, over
  the identity errors of the unwarped sources (+1e-5 noise, a fresh draw per scale);
* the photometric term is the mean over all pixels (Monodepth2's denominator: automasked
  pixels contribute their constant identity error and count in the mean);
* edge-aware smoothness on the mean-normalised sigmoid disparity at the scale's native
  resolution against the target image at that scale, weighted 1e-3 / 2^s;
* total = mean over scales.

The warps read at the projected pixel (grid_sample with align_corners=True, PyTorch 0.4.1's
behaviour, on which the published models were trained). `loss_settings` binds --sampling
once: `monodepth2_torch13` reads where Monodepth2's code reads on PyTorch >= 1.3
(`geometry.monodepth2_torch13_coords`), for every objective built on these settings (this
one, VDN, planes, the uncertainty baselines; ManyDepth refuses it, its reference passes
align_corners=True). Nothing else changes: the disparity upsampling passes
align_corners=False explicitly in Monodepth2, so it is the same on every PyTorch.

The pose of source f is predicted from the temporally ordered pair and inverted for f < 0,
or, with ground-truth poses (the ScanNet protocol, `pose_fn=ground_truth_poses`), read from
`batch.poses_gt`; the choice is made once in `make_objective` (`POSE_SOURCES`).
"""
from __future__ import annotations

from functools import partial
from typing import Sequence

import jax
import jax.numpy as jnp

from jaxdepth import geometry, photometric
from jaxdepth.models.outputs import DepthPoseOutputs


def source_poses(axisangle, translation, frame_ids: Sequence[int]):
    """(B, S, 3) x2 -> (B, S, 4, 4) target->source transforms; frames before the target are
    predicted from the pair (source, target) and so are inverted (Monodepth2 §1.3)."""
    mats = [geometry.pose_to_matrix(axisangle[:, j], translation[:, j], invert=fid < 0)
            for j, fid in enumerate(frame_ids[1:])]
    return jnp.stack(mats, axis=1)


def predicted_poses(outputs, batch, frame_ids: Sequence[int]):
    """(B, F - 1, 4, 4) target -> source transforms from the pose network's outputs."""
    del batch
    return source_poses(outputs.axisangle, outputs.translation, frame_ids)


def ground_truth_poses(outputs, batch, frame_ids: Sequence[int]):
    """(B, F - 1, 4, 4) target -> source transforms from `batch.poses_gt` (B, F, 4, 4),
    whose frame axis follows frame_ids like the images (index 0, the target, is dropped)."""
    del outputs
    if batch.poses_gt is None:
        raise ValueError("pose_source=gt: the batch has no poses_gt (use a dataset with "
                         "ground-truth poses, e.g. --dataset=scannet)")
    if batch.poses_gt.shape[1] != len(frame_ids):
        raise ValueError(f"poses_gt has {batch.poses_gt.shape[1]} frames, frame_ids "
                         f"{tuple(frame_ids)} {len(frame_ids)}")
    return batch.poses_gt[:, 1:]


# --pose_source -> the function giving the warps' source poses (chosen once per objective).
POSE_SOURCES = {"net": predicted_poses, "gt": ground_truth_poses}


def upsample_to(x, height, width):
    """(B, h, w, C) -> (B, height, width, C) bilinear with half-pixel centres."""
    if x.shape[1:3] == (height, width):
        return x
    return jax.image.resize(x, (x.shape[0], height, width, x.shape[3]), "bilinear")


def identity_errors(images, alpha):
    """(B, F, H, W, 3) -> (B, H, W, S): photometric error of each unwarped source."""
    target = images[:, 0]
    return jnp.concatenate(
        [photometric.reprojection_error(images[:, j], target, alpha)
         for j in range(1, images.shape[1])], axis=-1)


def reprojection_errors(images, depth, K, T, alpha, sampling=geometry.sample_at_centers):
    """(B, H, W, S): photometric error of each source warped into the target with `depth`;
    sampling: `geometry.SAMPLING` entry (where the warp reads, see `geometry.warp`)."""
    target = images[:, 0]
    errs = []
    for j in range(1, images.shape[1]):
        warped, _ = geometry.warp(images[:, j], depth, K, T[:, j - 1], sampling)
        errs.append(photometric.reprojection_error(warped, target, alpha))
    return jnp.concatenate(errs, axis=-1)


def scale_image(batch, s):
    """The clean target frame at scale s (scale 0 is the frame itself)."""
    return batch.images[:, 0] if s == 0 else batch.pyramid[s - 1]


def monodepth2_loss(outputs: DepthPoseOutputs, batch, key, *, frame_ids, scales,
                    min_depth=0.1, max_depth=100.0, ssim_alpha=0.85,
                    disparity_smoothness=1e-3, automask=True, identity_noise=1e-5,
                    sampling=geometry.sample_at_centers, pose_fn=predicted_poses):
    """Monodepth2's training loss. Returns (loss scalar, aux dict of scalars).

    pose_fn(outputs, batch, frame_ids) -> (B, F - 1, 4, 4) source poses (`POSE_SOURCES`);
    sampling: where the warps read (`geometry.SAMPLING`, --sampling)."""
    images = batch.images
    _, _, height, width, _ = images.shape
    T = pose_fn(outputs, batch, frame_ids)
    identity = identity_errors(images, ssim_alpha) if automask else None
    photo_terms, smooth_terms, mask_fracs = [], [], []
    total = 0.0
    for s, disp_s in zip(scales, outputs.disps):
        _, depth = geometry.disp_to_depth(upsample_to(disp_s, height, width), min_depth, max_depth)
        reproj = reprojection_errors(images, depth, batch.K, T, ssim_alpha, sampling)
        noise_key = jax.random.fold_in(key, s) if automask else None
        per_pixel, mask = photometric.min_reprojection(reproj, identity, noise_key, identity_noise)
        photo = jnp.mean(per_pixel)
        smooth = photometric.smoothness(photometric.normalize_disparity(disp_s),
                                        scale_image(batch, s))
        total = total + photo + disparity_smoothness * smooth / (2 ** s)
        photo_terms.append(photo)
        smooth_terms.append(smooth)
        mask_fracs.append(jnp.mean(mask))
    return total / len(scales), scale_summary(photo_terms, smooth_terms, mask_fracs, T)


def scale_summary(photo_terms, smooth_terms, mask_fracs, T) -> dict:
    """The logged scalars of a multi-scale photometric loss: per-scale photometric and
    smoothness terms averaged, the scale-0 automask fraction, the mean translation length."""
    return {"photometric": jnp.mean(jnp.stack(photo_terms)),
            "smoothness": jnp.mean(jnp.stack(smooth_terms)),
            "automask_fraction": mask_fracs[0],
            "translation_norm": translation_norm(T)}


def translation_norm(T):
    """Mean length of the source translations of T (B, S, 4, 4); inverting a pose keeps the
    length, so this equals the mean norm of the pose network's translation outputs."""
    return jnp.mean(jnp.linalg.norm(T[..., :3, 3], axis=-1))


def loss_settings(cfg) -> dict:
    """The photometric-loss keywords every objective built on Monodepth2's takes, with
    --sampling bound here once to its `geometry.SAMPLING` coordinate transform."""
    return dict(frame_ids=tuple(cfg.data.frame_ids), scales=tuple(cfg.model.scales),
                min_depth=cfg.model.min_depth, max_depth=cfg.model.max_depth,
                ssim_alpha=cfg.loss.ssim_alpha,
                disparity_smoothness=cfg.loss.disparity_smoothness,
                automask=cfg.loss.automask, identity_noise=cfg.loss.identity_noise,
                sampling=geometry.SAMPLING[cfg.loss.sampling])


def make_objective(cfg):
    """Binds the config once (no option branches inside the loss)."""
    return partial(monodepth2_loss, **loss_settings(cfg),
                   pose_fn=POSE_SOURCES[cfg.model.pose_source])
