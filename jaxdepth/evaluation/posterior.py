"""The posterior probe of a VDN checkpoint (bin/probe_posterior.py): where the location mu and
the scale sigma of its truncated-normal disparity posterior sit, on the images of a split and
on the VampPrior's pseudo-images.

A collapsed VDN looks healthy in its loss curve. Its location logits saturate (mu pinned at
1 / max_depth or 1 / min_depth, no photometric gradient through the sigmoid), the depth moves
into sigma, and the depth mode then sits at a bound. The probe shows it: quantiles of mu, sigma
and the location head's logit, the fraction of pixels at each bound of the disparity range and
at the scale clip, and the per-image spread of mu (0 for one depth everywhere).

With --gradients it also splits the training loss's gradient (`gradient_probe`): per parameter
group, the norm of the photometric term's gradient and of the weighted KL's, at the
checkpoint and at the run's initialisation. Adam scales each parameter's step by its own
gradient history, so where one term's gradient is orders of magnitude larger it alone sets
the direction whatever --kl_weight is (the VampPrior's collapse: README, "VDN's VampPrior").
"""
from __future__ import annotations

from typing import Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth import truncnorm
from jaxdepth.config import SCANNET_DATASETS, ConfigError, replace
from jaxdepth.evaluation.loader import eval_loader, ordered_batches
from jaxdepth.evaluation.model import load_checkpoint
from jaxdepth.models.layers import AUGMENT_RNG
from jaxdepth.models.outputs import SCALE_MAX, SCALE_MIN
from jaxdepth.objectives.vdn import disparity_bounds
from jaxdepth.training.collapse import BOUND_TOL
from jaxdepth.training.datasets import make_scannet_dataset

QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
# a sigmoid output this close to 0 or 1 has a logit beyond +-16: no gradient to speak of
_LOGIT_CLIP = 1e-7


def location_logits(loc: np.ndarray, low: float, high: float) -> np.ndarray:
    """The location head's pre-sigmoid output for scaled disparities loc in [low, high]
    (loc = low + (high - low) sigmoid(logit)); saturated values clip to about +-16."""
    s = np.clip((np.asarray(loc, np.float64) - low) / (high - low), _LOGIT_CLIP, 1 - _LOGIT_CLIP)
    return np.log(s) - np.log1p(-s)


def posterior_stats(loc: np.ndarray, scale: np.ndarray, low: float, high: float,
                    tol: float = BOUND_TOL) -> Dict:
    """loc, scale: (N, H, W) posterior location (scaled disparity) and scale of N images ->
    quantiles (`QUANTILES`) of loc, scale and the location logit; the fractions of pixels with
    loc within `tol` (relative) of the lower bound 1 / max_depth ('loc_at_far') or the upper
    bound 1 / min_depth ('loc_at_near'), and with the scale at its clip; the quantiles over
    images of each image's std of loc and of log(loc); and of the depth mode (VDN Eq. 8) over
    1 / loc, the depth of the location ('mode_over_location': 1 while sigma << loc, smaller
    as the mode moves near with a widening posterior)."""
    loc = np.asarray(loc, np.float64)
    scale = np.asarray(scale, np.float64)
    flat = loc.reshape(len(loc), -1)
    # the depth mode (VDN Eq. 8) times loc: 1 for a narrow posterior, below 1 where the mode
    # has moved toward the camera
    mode = np.asarray(truncnorm.depth_mode(loc, scale, 1.0 / high, 1.0 / low), np.float64)
    return {
        "images": int(len(loc)),
        "loc_quantiles": np.quantile(loc, QUANTILES).tolist(),
        "scale_quantiles": np.quantile(scale, QUANTILES).tolist(),
        "logit_quantiles": np.quantile(location_logits(loc, low, high), QUANTILES).tolist(),
        "mode_over_location_quantiles": np.quantile(mode * loc, QUANTILES).tolist(),
        "loc_at_far": float(np.mean(loc <= low * (1 + tol))),
        "loc_at_near": float(np.mean(loc >= high * (1 - tol))),
        "scale_at_floor": float(np.mean(scale <= SCALE_MIN * (1 + tol))),
        "scale_at_ceiling": float(np.mean(scale >= SCALE_MAX * (1 - tol))),
        "loc_std_per_image": np.quantile(flat.std(axis=1), QUANTILES).tolist(),
        "log_loc_std_per_image": np.quantile(np.log(flat).std(axis=1), QUANTILES).tolist(),
    }


def probe_checkpoint(checkpoint: str, data_path: str, split_file: str, *,
                     max_images: int = 64, batch_size: int = 4, img_ext: str = "",
                     num_threads: int = 2, gradients: bool = False) -> Dict:
    """`posterior_stats` of a VDN checkpoint on the first `max_images` images of a split
    ('split'), and with the VampPrior on its pseudo-images ('pseudo_inputs'); with
    `gradients`, `gradient_probe` ('gradients')."""
    cfg, method, variables = load_checkpoint(checkpoint)
    if cfg.loss.method != "vdn":
        raise ConfigError(f"--checkpoint={checkpoint}: a {cfg.loss.method} run; the posterior "
                          "probe reads the truncated-normal posterior of --method=vdn")
    low, high = disparity_bounds(cfg.model.min_depth, cfg.model.max_depth)
    locs, scales = [], []
    loader = split_loader(cfg, method, data_path, split_file, batch_size, img_ext, num_threads)
    for batch in loader.epoch(0):
        out = method.predict(variables, batch.images[:, 0])
        locs.extend(out["loc"][..., 0])
        scales.extend(out["scale"][..., 0])
        if len(locs) >= max_images:
            break
    result = {"checkpoint": checkpoint, "prior": cfg.vdn.prior, "low": low, "high": high,
              "split": posterior_stats(np.stack(locs[:max_images]),
                                       np.stack(scales[:max_images]), low, high)}
    pseudo = pseudo_images(variables)
    if pseudo is not None:
        out = method.predict(variables, pseudo)
        result["pseudo_inputs"] = posterior_stats(out["loc"][..., 0], out["scale"][..., 0],
                                                  low, high)
    if gradients:
        result["gradients"] = gradient_probe(cfg, method, variables, data_path, split_file,
                                             batch_size=batch_size, img_ext=img_ext,
                                             num_threads=num_threads)
    return result


def parameter_group(path) -> str:
    """'depth/encoder', 'depth/decoder', 'depth/scale_decoder', 'pose', 'pseudo_inputs' for a
    parameter's tree path."""
    names = [str(getattr(p, "key", p)) for p in path]
    return "/".join(names[:2]) if names[0] == "depth" else names[0]


def loss_terms(method, batch, key):
    """(params, batch_stats) -> [photometric term, kl_weight * KL] of a VDN method's objective
    (automask on) on one batch, in train mode as a training step computes them (batch
    statistics; the same key for the network and the loss)."""
    kl_weight = method.cfg.vdn.kl_weight

    def terms(params, batch_stats):
        outputs, _ = method.model.apply({"params": params, "batch_stats": batch_stats}, batch,
                                        train=True, mutable=["batch_stats"],
                                        rngs={AUGMENT_RNG: key})
        _, aux = method.objective(outputs, batch, key)
        return jnp.stack([aux["photometric"], kl_weight * aux["kl"]])

    return terms


def term_jacobian(method, batch, key):
    """A jitted variables -> pytree of the parameters' shape with a leading axis of 2: the
    gradients of the two `loss_terms`, one reverse pass per term (`jax.jacrev`)."""
    jac = jax.jit(jax.jacrev(loss_terms(method, batch, key)))
    return lambda variables: jac(variables["params"], variables["batch_stats"])


def group_norms(jacobian) -> Dict[str, Dict[str, float]]:
    """{group: {'photometric': norm, 'kl': norm}} of a `term_jacobian` result, the norms
    over each `parameter_group`."""
    out: Dict[str, Dict[str, float]] = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(jacobian)[0]:
        sq = np.sum(np.square(np.asarray(leaf, np.float64)).reshape(2, -1), axis=1)
        group = out.setdefault(parameter_group(path), {"photometric": 0.0, "kl": 0.0})
        group["photometric"] += float(sq[0])
        group["kl"] += float(sq[1])
    return {g: {k: v ** 0.5 for k, v in terms.items()} for g, terms in sorted(out.items())}


def split_loader(cfg, method, data_path: str, split_file: str, batch_size: int = 4,
                 img_ext: str = "", num_threads: int = 2, *, sources: bool = False):
    """The test-time batches of a split, in order: a KITTI-format split file (with `sources`,
    also the source frames the objective warps, and the poses with --pose_source=gt), or
    for a ScanNet-format run a scene list of its data (targets every 10th frame, sources
    and poses always)."""
    if cfg.data.dataset in SCANNET_DATASETS:
        ds = make_scannet_dataset(replace(cfg, data=dict(data_path=data_path)), split_file,
                                  train=False)
        return ordered_batches(ds, batch_size, num_threads)
    extra = (dict(frame_ids=cfg.data.frame_ids, load_poses=cfg.model.pose_source == "gt")
             if sources else {})
    return eval_loader(data_path, (cfg.data.height, cfg.data.width), split_file,
                       batch_size=batch_size, num_threads=num_threads, method=method,
                       img_ext=img_ext, **extra)


def first_batch(cfg, method, data_path: str, split_file: str, batch_size: int = 4,
                img_ext: str = "", num_threads: int = 2):
    """The first batch of a split with the source frames the objective warps (test-time: no
    augmentation)."""
    loader = split_loader(cfg, method, data_path, split_file, batch_size, img_ext,
                          num_threads, sources=True)
    return next(iter(loader.epoch(0)))


def gradient_probe(cfg, method, variables, data_path: str, split_file: str, *,
                   batch_size: int = 4, img_ext: str = "", num_threads: int = 2) -> Dict:
    """`group_norms` of the `term_jacobian` at the checkpoint and at the run's initialisation
    (the seed's fresh weights, which a run starts from without --weights_init), on the first
    batch of a split."""
    batch = first_batch(cfg, method, data_path, split_file, batch_size, img_ext, num_threads)
    jacobian = term_jacobian(method, batch, jax.random.key(cfg.run.seed + 1))
    initial = method.model.init(jax.random.key(cfg.run.seed), batch, train=False)
    return {"images": int(batch.images.shape[0]),
            "checkpoint": group_norms(jacobian(variables)),
            "initialisation": group_norms(jacobian(initial))}


def pseudo_images(variables) -> Optional[np.ndarray]:
    """The VampPrior's (K, H, W, 3) pseudo-images of a VDN's variables (None: fixed prior)."""
    images = variables["params"].get("pseudo_inputs", {}).get("images")
    return None if images is None else np.asarray(images)


def format_probe(result: Dict) -> str:
    """The probe as a table: one row per quantity, one column per quantile."""
    head = "".join(f"{f'q{round(100 * q)}':>10s}" for q in QUANTILES)
    lines = [f"posterior probe of {result['checkpoint']} (--prior={result['prior']}, scaled "
             f"disparity range {result['low']:.4g} .. {result['high']:.4g})"]
    for part in ("split", "pseudo_inputs"):
        stats = result.get(part)
        if stats is None:
            continue
        lines.append(f"{part + ' (' + str(stats['images']) + ' images)':<36s}{head}")
        for name in ("loc", "scale", "logit", "mode_over_location", "loc_std_per_image",
                     "log_loc_std_per_image"):
            key = name if name.endswith("per_image") else f"{name}_quantiles"
            lines.append(f"  {name:<34s}" + "".join(f"{v:10.4g}" for v in stats[key]))
        lines.append(f"  pixels at the far bound {stats['loc_at_far']:.1%}, at the near bound "
                     f"{stats['loc_at_near']:.1%}; scale at its floor "
                     f"{stats['scale_at_floor']:.1%}, at its ceiling "
                     f"{stats['scale_at_ceiling']:.1%}")
    grads = result.get("gradients")
    if grads:
        lines.append(f"gradient norms on {grads['images']} images (photometric term, "
                     "kl_weight * KL, and their ratio), automask on")
        lines.append(f"  {'':<22s}" + "".join(f"{h:>36s}" for h in ("at the checkpoint",
                                                                    "at initialisation")))
        for group in grads["checkpoint"]:
            row = f"  {group:<22s}"
            for part in ("checkpoint", "initialisation"):
                g = grads[part][group]
                ratio = g["kl"] / g["photometric"] if g["photometric"] > 0 else float("inf")
                row += f"{g['photometric']:12.3g}{g['kl']:12.3g}{ratio:12.3g}"
            lines.append(row)
    return "\n".join(lines)
