"""Self-teaching baseline (Poggi et al., CVPR 2020, "Self").

A student with VDN's two-decoder depth network (sigmoid disparity + a log-scale head) regresses
the sigmoid disparity of a trained, frozen Monodepth2 teacher (its scale-0 output on the
un-augmented target image, computed inside the same step with the teacher's running BatchNorm
statistics and stop_gradient). No photometric term and no pose network: the student is
supervised by the teacher alone. Per pixel, with student disparity d, teacher disparity t and
log scale s, the Laplacian negative log-likelihood

    nll(d, t, s) = |d - t| exp(-s) + s             (+ log 2, dropped)

is averaged over pixels at every scale (the student's scale-s outputs upsampled to full
resolution, as Monodepth2 upsamples its disparity) and over scales. The Laplacian scale
b = exp(s) at scale 0 is the uncertainty (sigmoid-disparity units).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdepth.models.outputs import SelfTeachingOutputs
from jaxdepth.objectives import monodepth2 as md2


def laplacian_nll(pred, target, log_scale):
    """Per-pixel Laplacian negative log-likelihood without its constant log 2:
    |pred - target| exp(-log_scale) + log_scale. Shapes broadcast."""
    return jnp.abs(pred - target) * jnp.exp(-log_scale) + log_scale


def self_teaching_loss(outputs: SelfTeachingOutputs, batch, key):
    """Mean over scales of the mean per-pixel `laplacian_nll`. Returns (loss, aux scalars)."""
    del key
    _, _, height, width, _ = batch.images.shape
    target = jax.lax.stop_gradient(outputs.teacher_disp)
    nll_terms, abs_terms = [], []
    for disp_s, log_scale_s in zip(outputs.disps, outputs.log_scales):
        d = md2.upsample_to(disp_s, height, width)
        s = md2.upsample_to(log_scale_s, height, width)
        nll_terms.append(jnp.mean(laplacian_nll(d, target, s)))
        abs_terms.append(jnp.mean(jnp.abs(d - target)))
    loss = jnp.mean(jnp.stack(nll_terms))
    aux = {"abs_to_teacher": abs_terms[0], "mean_log_scale": jnp.mean(outputs.log_scales[0])}
    return loss, aux


def make_objective(cfg):
    """The objective has no settings: the scales are those the network outputs."""
    del cfg
    return self_teaching_loss
