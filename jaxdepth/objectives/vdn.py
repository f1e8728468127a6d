"""The VDN objective: a truncated-normal disparity posterior trained by its ELBO (VDN Eq. 6).

Network outputs per decoder scale s: the location head's sigmoid disparity mu_s and the scale
head's sigma_s (a linear output, `clip_scale`: scale_init + scale_gain * raw, clipped to
[1e-6, 3]). Both are upsampled (bilinear, as Monodepth2 upsamples its disparity) to the
training size, and the location is mapped to Monodepth2's scaled disparity, so the posterior
of scale s is, per full-resolution pixel,

    q_s(x) = TN(x; 1/max_depth + (1/min_depth - 1/max_depth) mu_s, sigma_s;
                1/max_depth, 1/min_depth)                                    (VDN Eq. 7)

over scaled disparity x; sigma is in the same scaled-disparity units (the paper does not say
which units; these make the fixed prior TN(0.5, 2.0) and sigma <= 3 act on one axis).

Loss of one step, for S reparametrised samples x_1..x_S of every q_s:

    loss = 1/|scales| sum_s [ 1/S sum_i photo_s(1 / x_i)                  (- log-likelihood)
                             + kl_weight * 1/S sum_i mean_pixels(log q_s(x_i) - log p_s(x_i))
                             + disparity_smoothness / 2^s * smooth(mu_s) ]

photo_s(depth) is Monodepth2's photometric term with that depth (warp of every source,
SSIM + L1, per-pixel minimum with automasking, mean over ALL pixels: `objectives.monodepth2`'s
functions); the smoothness acts on the location (a penalty on the samples would only shrink
sigma).

KL normalisation: the KL term is the per-pixel Monte-Carlo KL of `priors.kl_monte_carlo`
(the same samples as the photometric term) in nats, averaged over pixels and the batch
exactly as the photometric term is. With the paper's unnormalised likelihood
p(I | D) = exp(-sum_pixels pe), kl_weight = 1 is therefore the exact negative ELBO divided by
the number of pixels; smaller weights (--kl_weight; the configs use 1e-2, the paper does not
report its value) temper the KL, i.e. trade a sharper likelihood for less pull toward the
prior. The balance sets the posterior width: for a pixel whose photometric error has
curvature c in x, the optimum is roughly sigma^2 ~ kl_weight / c, so sigma grows where the
image constrains depth least (textureless surfaces, c -> 0).

The prior is chosen once (`make_objective`): the fixed TN(0.5, 2.0) or the VampPrior, the
per-pixel mixture of the posteriors the network predicts at scale s for its K pseudo-images
(no stop_gradient: the pseudo-images and the network learn the prior, as in Tomczak &
Welling). All decoder scales and all samples are one vectorised computation (a scale axis
and a sample axis, vmapped), or, with `sample_batch` > 0, a `lax.map` over chunks of that
many samples of the `jax.checkpoint`-ed per-sample function (memory of one chunk instead of
all S). Densities and samples use `vdn_posterior`, the fast path of `jaxdepth.truncnorm`
for locations inside the interval (always the case here).
"""
from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxdepth import geometry, photometric, priors
from jaxdepth.models.outputs import VDNOutputs, clip_scale
from jaxdepth.objectives import monodepth2 as md2, vdn_posterior


def scale_head(cfg):
    """The configured scale activation (--scale_init, --scale_gain)."""
    return functools.partial(clip_scale, init=cfg.vdn.scale_init, gain=cfg.vdn.scale_gain)


def disparity_bounds(min_depth, max_depth):
    """(low, high) = (1 / max_depth, 1 / min_depth): the support of the disparity posterior."""
    return 1.0 / max_depth, 1.0 / min_depth


def posterior_params(sigmoid_disp, scale, height, width, min_depth, max_depth):
    """(B, h, w, 1) sigmoid location and scale -> full-resolution (loc, scale), each
    (B, height, width, 1), loc in scaled disparity [1 / max_depth, 1 / min_depth]."""
    sig = md2.upsample_to(sigmoid_disp, height, width)
    loc, _ = geometry.disp_to_depth(sig, min_depth, max_depth)
    return loc, md2.upsample_to(scale, height, width)


def sample_photometric(disp_sample, images, K, T, identity, noise_key, *, ssim_alpha=0.85,
                       identity_noise=1e-5, sampling=geometry.sample_at_centers):
    """Monodepth2's photometric term for one disparity sample.

    disp_sample: (B, H, W, 1) scaled disparity; images: (B, F, H, W, 3); K: (B, 3, 3);
    T: (B, F - 1, 4, 4); identity: (B, H, W, F - 1) identity errors or None (no automask).
    Returns (mean over all pixels of the per-pixel minimum reprojection, automask fraction).
    The identity noise uses the same key for every sample, so the samples differ only in depth.
    sampling: where the warps read (`geometry.SAMPLING`).
    """
    depth = 1.0 / disp_sample
    reproj = md2.reprojection_errors(images, depth, K, T, ssim_alpha, sampling)
    key = noise_key if identity is not None else None
    per_pixel, mask = photometric.min_reprojection(reproj, identity, key, identity_noise)
    return jnp.mean(per_pixel), jnp.mean(mask)


def sample_kl(disp_sample, loc, scale, low, high, prior_log_prob_fn):
    """Mean over pixels of log q(x) - log p(x) for one sample x: (B, H, W, 1) -> scalar,
    the per-sample term of the Monte-Carlo KL (`priors.kl_monte_carlo`), with log q from
    `vdn_posterior` (the posterior's location is inside its interval)."""
    log_q = vdn_posterior.log_prob(disp_sample, loc, scale, low, high)
    return jnp.mean(log_q - prior_log_prob_fn(disp_sample))


def map_samples(fn: Callable, samples, sample_batch: int = 0):
    """fn over the leading sample axis of `samples` (S, ...) without a Python loop.

    sample_batch = 0 (or >= S): one `vmap`, everything of all S samples in memory at once.
    sample_batch = k > 0: `lax.map` over chunks of k samples of the rematerialised `fn`, so
    the backward pass keeps one chunk's warps and SSIM maps at a time (S only sets the trip
    count of a loop, never the size of the program).
    """
    num = samples.shape[0]
    if sample_batch <= 0 or sample_batch >= num:
        return jax.vmap(fn)(samples)
    return jax.lax.map(jax.checkpoint(fn), samples, batch_size=sample_batch)


class Prior(NamedTuple):
    """A prior chosen once by `make_objective`.

    params(outputs, height, width, min_depth, max_depth) -> pytree whose leaves have a
    leading scale axis (one entry per decoder scale), or () for a parameter-free prior;
    log_prob(x, params_of_one_scale, low, high) -> log p(x) per pixel.
    """

    params: Callable
    log_prob: Callable


def _fixed_params(outputs, height, width, min_depth, max_depth):
    del outputs, height, width, min_depth, max_depth
    return ()


def _fixed_log_prob(x, params, low, high):
    """log TN(x; 0.5, 2.0, low, high) as one scalar constant minus the quadratic: the
    normaliser comes from `priors.fixed_prior_log_prob` at a single point x0 (exact algebra,
    log p(x) = log p(x0) - (z^2 - z0^2) / 2), instead of all of truncnorm's branches per
    sample and pixel."""
    del params
    loc, scale = priors.FIXED_PRIOR_LOC, priors.FIXED_PRIOR_SCALE
    x0 = 0.5 * (low + high)
    z0 = (x0 - loc) / scale
    const = priors.fixed_prior_log_prob(jnp.asarray(x0, jnp.float32), low, high) + 0.5 * z0 * z0
    z = (x - loc) / scale
    return const - 0.5 * z * z


def _vamp_params(outputs: VDNOutputs, height, width, min_depth, max_depth):
    """(pseudo loc, pseudo scale), each (n_scales, K, H, W, 1): every scale's pseudo-image
    posteriors upsampled like the real posteriors."""
    if outputs.pseudo_disps is None:
        raise ValueError("vdn: the VampPrior needs pseudo-input outputs; build the network "
                         "with num_pseudo_inputs > 0 (or use --prior=fixed)")
    pairs = [posterior_params(d, s, height, width, min_depth, max_depth)
             for d, s in zip(outputs.pseudo_disps, outputs.pseudo_scales)]
    return (jnp.stack([p[0] for p in pairs]), jnp.stack([p[1] for p in pairs]))


def _vamp_log_prob(x, params, low, high):
    pseudo_loc, pseudo_scale = params
    return vdn_posterior.mixture_log_prob(x, pseudo_loc, pseudo_scale, low, high)


# The fixed TN(0.5, 2.0) prior (VDN §4.3) and the VampPrior (VDN Eq. 10): at every
# full-resolution pixel the mixture of the K posteriors predicted for the pseudo-images.
FIXED_PRIOR = Prior(_fixed_params, _fixed_log_prob)
VAMP_PRIOR = Prior(_vamp_params, _vamp_log_prob)
PRIORS = {"fixed": FIXED_PRIOR, "vamp": VAMP_PRIOR}


def vamp_with_fixed(weight: float) -> Prior:
    """p = (1 - weight) VampPrior + weight TN(0.5, 2.0) per pixel (--prior_fixed_weight).

    Why: at the start of training the pseudo-image posteriors are narrow (sigma ~0.02) and
    sit away from the real ones, so a real sample is tens of component widths from every
    component; log p(x) then falls like -z^2 / 2 and its gradient grows like 1 / sigma^2.
    Measured at initialisation on 8 synthetic driving images (kl_weight 1e-3,
    `bin/probe_posterior.py --gradients`): the weighted KL's gradient is 215x the photometric
    gradient on the location decoder and 761x on the encoder. Within 40 steps at lr 5e-4
    the depth map flattens at the near bound 1 / min_depth: median location 9.75 of 10
    (logit 3.7), per-image spread of log disparity 0.004, 10 % of the pixels and 30 % of
    the pseudo-image pixels at the bound (pseudo logits ~16, no gradient), validation
    abs_rel 0.600 (one depth everywhere): a network that answers every input alike makes
    posterior and prior agree (KL ~0). The fixed component caps -log p(x) at -log(weight) -
    log TN(x; 0.5, 2.0): far from the pseudo-images the KL acts like the fixed prior's
    (which trains at that rate), and near them it is the VampPrior's. At weight 0.1 the
    ratios at initialisation fall to 5.3x and 16.5x (the fixed prior alone: 1.6x and 1.6x).
    """
    log_w, log_v = math.log(weight), math.log1p(-weight)

    def log_prob(x, params, low, high):
        return _mixture_log_prob(_vamp_log_prob(x, params, low, high),
                                 _fixed_log_prob(x, (), low, high), log_v, log_w)

    return Prior(_vamp_params, log_prob)


def _mixture_log_prob(vamp, fixed, log_v, log_w):
    """log(v VampPrior + w fixed) from the two log densities and log v, log w."""
    return jnp.logaddexp(log_v + vamp, log_w + fixed)


def annealed_vamp_with_fixed(weight) -> Prior:
    """`vamp_with_fixed` for a traced weight w in [0, 1] (--prior_fixed_anneal_epochs): at
    w = 1 exactly the fixed prior, at w = 0 exactly the VampPrior, the mixture between.

    Why: the fixed prior trains at the demo's rate and leaves the flat start early; annealed
    from it, the VampPrior's pseudo-images can follow posteriors that already depend on
    their image instead of pulling untrained ones together (`vamp_with_fixed`). Measured on
    the synthetic driving data at lr 5e-4 (README, "VDN's VampPrior"): both seeds train
    (abs_rel 0.244 / 0.253 against 0.269 / 0.263 unannealed), but the depth is placed near
    within ~100 steps, while w is still ~0.5, and stays there whatever w ends at (0 or 0.1):
    where the VampPrior holds the density, the fixed component's responsibility, and so its
    pull, is ~0."""
    w = jnp.asarray(weight, jnp.float32)
    inner = jnp.clip(w, 1e-6, 1.0 - 1e-6)    # the mixture's logs stay finite at the ends

    def log_prob(x, params, low, high):
        vamp = _vamp_log_prob(x, params, low, high)
        fixed = _fixed_log_prob(x, (), low, high)
        mixed = _mixture_log_prob(vamp, fixed, jnp.log1p(-inner), jnp.log(inner))
        return jnp.where(w >= 1.0, fixed, jnp.where(w <= 0.0, vamp, mixed))

    return Prior(_vamp_params, log_prob)


def fixed_weight_at(progress, final_weight, anneal_epochs):
    """--prior_fixed_anneal_epochs: the fixed prior's weight after `progress` epochs, linear
    from 1 to final_weight over anneal_epochs, then final_weight."""
    return 1.0 - (1.0 - final_weight) * _ramp(progress, anneal_epochs)


def _ramp(progress, epochs):
    """The share of a linear warm-up done after `progress` epochs: min(1, progress / epochs)
    (--kl_warmup_epochs, --prior_fixed_anneal_epochs)."""
    return jnp.minimum(1.0, progress / epochs)


def make_prior(cfg) -> Prior:
    """--prior, with --prior_fixed_weight mixed into the VampPrior."""
    if cfg.vdn.prior == "vamp" and cfg.vdn.prior_fixed_weight > 0:
        return vamp_with_fixed(cfg.vdn.prior_fixed_weight)
    return PRIORS[cfg.vdn.prior]


def posterior_samples(outputs: VDNOutputs, key, height, width, min_depth, max_depth,
                      num_samples):
    """The posteriors of all scales stacked on a scale axis and their samples.

    Returns (loc, scale) each (n_scales, B, H, W, 1) at full resolution and samples
    (num_samples, n_scales, B, H, W, 1) from one `vdn_posterior.sample` call (the same
    draws as `truncnorm.sample(key, loc, scale, ...)`, faster for interior locations),
    so the sample axis is a shape, not a loop. `vdn_loss` passes the first half of
    jax.random.split(key).
    """
    low, high = disparity_bounds(min_depth, max_depth)
    pairs = [posterior_params(d, sc, height, width, min_depth, max_depth)
             for d, sc in zip(outputs.disps, outputs.scales)]
    loc = jnp.stack([p[0] for p in pairs])
    scale = jnp.stack([p[1] for p in pairs])
    return loc, scale, vdn_posterior.sample(key, loc, scale, low, high, num_samples)


def vdn_loss(outputs: VDNOutputs, batch, key, *, frame_ids, scales, prior: Prior = VAMP_PRIOR,
             min_depth=0.1, max_depth=100.0, ssim_alpha=0.85, disparity_smoothness=1e-3,
             automask=True, identity_noise=1e-5, num_samples=10, kl_weight=1e-2,
             sample_batch=0, sampling=geometry.sample_at_centers, pose_fn=md2.predicted_poses,
             kl_warmup_epochs=0, prior_fixed_weight=0.0, prior_fixed_anneal_epochs=0,
             progress=None):
    """VDN's negative ELBO (module docstring). Returns (loss scalar, aux dict of scalars).

    With kl_warmup_epochs = N > 0 (--kl_warmup_epochs, not in the paper) the KL's weight is
    kl_weight * min(1, progress / N), progress being the epochs done after this update
    (`make_train_step` passes it; None, e.g. in the posterior probe: the full weight), and aux
    gets that weight as 'kl_weight'. With prior_fixed_anneal_epochs = N > 0
    (--prior_fixed_anneal_epochs, not in the paper) the prior is the VampPrior mixed with the
    fixed prior at weight `fixed_weight_at(progress, prior_fixed_weight, N)` (no progress:
    prior_fixed_weight), instead of `prior`; aux gets it as 'prior_fixed_weight'.

    All decoder scales are one vectorised computation: their full-resolution posteriors are
    stacked on a scale axis, sampled with one call ((S, n_scales, B, H, W, 1) samples from
    `sample_key`), and the per-sample, per-scale term (photometric + KL) is vmapped over the
    scale axis inside `map_samples` over the sample axis. The automask noise of scale s uses
    fold_in(noise_key, s), as Monodepth2 draws one per scale. pose_fn gives the source poses
    (`monodepth2.POSE_SOURCES`: the pose network's, or batch.poses_gt).
    """
    images = batch.images
    _, _, height, width, _ = images.shape
    low, high = disparity_bounds(min_depth, max_depth)
    T = pose_fn(outputs, batch, frame_ids)
    if prior_fixed_anneal_epochs:
        fixed_weight = (prior_fixed_weight if progress is None else
                        fixed_weight_at(progress, prior_fixed_weight, prior_fixed_anneal_epochs))
        prior = annealed_vamp_with_fixed(fixed_weight)
    identity = md2.identity_errors(images, ssim_alpha) if automask else None
    sample_key, noise_key = jax.random.split(key)
    loc, scale, samples = posterior_samples(outputs, sample_key, height, width, min_depth,
                                            max_depth, num_samples)
    prior_params = prior.params(outputs, height, width, min_depth, max_depth)
    noise_keys = jnp.stack([jax.random.fold_in(noise_key, s) for s in scales])

    def per_scale(x, loc_s, scale_s, params_s, nkey):
        photo, mask = sample_photometric(x, images, batch.K, T, identity, nkey,
                                         ssim_alpha=ssim_alpha, identity_noise=identity_noise,
                                         sampling=sampling)
        kl = sample_kl(x, loc_s, scale_s, low, high,
                       lambda v: prior.log_prob(v, params_s, low, high))
        return photo, kl, mask

    def per_sample(x):  # (n_scales, B, H, W, 1) -> three (n_scales,) terms
        return jax.vmap(per_scale)(x, loc, scale, prior_params, noise_keys)

    photo, kl, mask = map_samples(per_sample, samples, sample_batch)   # (S, n_scales) each
    photo, kl = jnp.mean(photo, axis=0), jnp.mean(kl, axis=0)
    smooth = jnp.stack([photometric.smoothness(photometric.normalize_disparity(d),
                                               md2.scale_image(batch, s))
                        for s, d in zip(scales, outputs.disps)])
    weights = jnp.asarray([1.0 / 2 ** s for s in scales], smooth.dtype)
    weight = kl_weight
    if kl_warmup_epochs and progress is not None:
        weight = kl_weight * _ramp(progress, kl_warmup_epochs)
    loss = jnp.mean(photo + weight * kl + disparity_smoothness * weights * smooth)
    aux = {"photometric": jnp.mean(photo), "kl": jnp.mean(kl), "smoothness": jnp.mean(smooth),
           "automask_fraction": jnp.mean(mask[:, 0]),
           "mean_scale": jnp.mean(outputs.scales[0]),
           "translation_norm": md2.translation_norm(T)}
    if kl_warmup_epochs:
        aux["kl_weight"] = jnp.asarray(weight, jnp.float32)
    if prior_fixed_anneal_epochs:
        aux["prior_fixed_weight"] = jnp.asarray(fixed_weight, jnp.float32)
    return loss, aux


def make_objective(cfg):
    """Binds the config once; the prior (--prior) is chosen here, not branched on in the loss.
    With --kl_warmup_epochs or --prior_fixed_anneal_epochs the objective asks
    `make_train_step` for the progress."""
    objective = functools.partial(
        vdn_loss, **md2.loss_settings(cfg), prior=make_prior(cfg),
        num_samples=cfg.vdn.num_samples, kl_weight=cfg.vdn.kl_weight,
        sample_batch=cfg.vdn.sample_batch, pose_fn=md2.POSE_SOURCES[cfg.model.pose_source],
        kl_warmup_epochs=cfg.vdn.kl_warmup_epochs, prior_fixed_weight=cfg.vdn.prior_fixed_weight,
        prior_fixed_anneal_epochs=cfg.vdn.prior_fixed_anneal_epochs)
    objective.needs_progress = (cfg.vdn.kl_warmup_epochs > 0
                                or cfg.vdn.prior_fixed_anneal_epochs > 0)
    return objective
