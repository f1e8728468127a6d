"""What the networks return: one NamedTuple per network family, and the VDN scale head's
activation. They live with the models so that imports run downwards (objectives read these
outputs; models never import objectives)."""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp


class DepthPoseOutputs(NamedTuple):
    """What the Monodepth2 network pair returns.

    disps:       tuple over scales of (B, H / 2^s, W / 2^s, 1) sigmoid disparity.
    axisangle:   (B, S, 3) per source frame (frame_ids[1:] order), as predicted; None
                 when the network has no pose branch (ground-truth poses).
    translation: (B, S, 3), or None likewise.
    """

    disps: tuple
    axisangle: jax.Array
    translation: jax.Array


class VDNOutputs(NamedTuple):
    """What the VDN network returns (also used by the photometric-uncertainty baseline,
    whose second head is a log photometric scale instead of a disparity scale).

    disps:         tuple over scales of (B, H / 2^s, W / 2^s, 1) sigmoid disparity (location).
    scales:        tuple over scales of (B, H / 2^s, W / 2^s, 1) second-head output.
    axisangle:     (B, F - 1, 3) per source frame; translation: (B, F - 1, 3); both None
                   without a pose network (ground-truth poses).
    pseudo_disps:  None, or tuple over scales of (K, H / 2^s, W / 2^s, 1): the location the
                   network predicts for each VampPrior pseudo-image.
    pseudo_scales: None, or tuple over scales of (K, H / 2^s, W / 2^s, 1).
    """

    disps: tuple
    scales: tuple
    axisangle: jax.Array
    translation: jax.Array
    pseudo_disps: Optional[tuple] = None
    pseudo_scales: Optional[tuple] = None


SCALE_MIN, SCALE_MAX = 1e-6, 3.0   # VDN's clip of the scale head (paper §4.1)
# The scale head is linear, scale = clip(init + gain * raw). The freshly initialised head
# outputs raw values of about +-0.3 around 0. Without an offset half of all pixels (and of the
# pseudo-image pixels) would start at the 1e-6 floor, where the clip has no gradient and the
# VampPrior is a mixture of needles: log p(x) ~ -(x - mu_k)^2 / 2e-12, a KL of ~1e10 nats per
# pixel (measured on the tiny synthetic set) that swamps the photometric term.
# An offset of 0.5 with gain 1 (SCALE_OFFSET) avoids that but starts far too broad: scene
# disparities are mostly 0.01-0.5, so sigma 0.5 makes the truncated normal almost independent
# of its location (no photometric gradient reaches mu) and on the synthetic driving data the
# posterior never narrowed (mean sigma 2.2-2.6 after 500 steps, the fixed prior's 2.0).
# The configs therefore start at sigma = 0.02 +- 0.015 (--scale_init 0.02, --scale_gain 0.05).
SCALE_OFFSET = 0.5


def clip_scale(raw, init=SCALE_OFFSET, gain=1.0):
    """VDN scale head: linear output init + gain * raw clipped to [1e-6, 3]. Below 1e-6 the
    posterior is a delta whose log density (-log sigma) and its gradients blow up; above 3
    the truncated normal on [1 / max_depth, 1 / min_depth] is already nearly uniform."""
    return jnp.clip(init + gain * raw, SCALE_MIN, SCALE_MAX)


class SelfTeachingOutputs(NamedTuple):
    """disps, log_scales: tuples over scales of (B, H / 2^s, W / 2^s, 1) student outputs;
    teacher_disp: (B, H, W, 1) the teacher's scale-0 sigmoid disparity (no gradient)."""

    disps: tuple
    log_scales: tuple
    teacher_disp: jax.Array


class PlanesOutputs(NamedTuple):
    """What `PlanesNet` returns.

    disps:       tuple over scales of (B, H / 2^s, W / 2^s, 1) sigmoid-range disparity, the
                 input of `geometry.disp_to_depth` (with N2D: the planes' own-pixel inverse
                 depth mapped back to (0, 1), see `planes.bounded_planes`).
    coeffs:      tuple over scales of (B, H / 2^s, W / 2^s, 3) plane coefficients n with
                 n^T P = 1 in the camera frame (empty tuple without N2D).
    axisangle:   (B, S, 3), translation: (B, S, 3) per source frame (frame_ids[1:] order).
    """

    disps: tuple
    coeffs: tuple
    axisangle: jax.Array
    translation: jax.Array


class ManyDepthOutputs(NamedTuple):
    """What `ManyDepthNet` returns.

    disps:         tuple over scales of (B, H / 2^s, W / 2^s, 1) multi-frame sigmoid disparity.
    teacher_disps: the same for the single-frame teacher.
    axisangle, translation: (B, S, 3) per source frame (frame_ids[1:] order), as predicted.
    argmin_depth:  (B, H / 4, W / 4, 1) depth of the cheapest cost-volume hypothesis.
    observed:      (B, H / 4, W / 4, 1) float, 1 where every hypothesis had a valid sample.
    lookup_mode:   (B,) int32, LOOKUP_REAL / LOOKUP_STATIC / LOOKUP_MISSING.
    depth_bins:    (2,) the (min, max) depth range the cost volume used.
    """

    disps: tuple
    teacher_disps: tuple
    axisangle: jax.Array
    translation: jax.Array
    argmin_depth: jax.Array
    observed: jax.Array
    lookup_mode: jax.Array
    depth_bins: jax.Array
