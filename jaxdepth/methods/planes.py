"""``--method planes``: piecewise-planar depth (seed 003), Monodepth2 with a 3 / 4 / 6-channel
depth input, the Normal-to-Depth plane head and the superpixel / normal losses.

The variants of the paper's Table 4 are flags (`PlanesConfig`), chosen once here: the model's
input channels and head, and the objective's smoothness term and normal loss
(`jaxdepth.objectives.planes.make_objective`). The model reads ``batch.images_aug``,
``batch.superpixels`` and ``batch.K``; the loaders carry superpixels whenever the variant uses
them (`superpixel_settings`, handed to the loaders by `loader_options`).
"""
from __future__ import annotations

import logging
from typing import Optional

import jax.numpy as jnp
import numpy as np

from jaxdepth import geometry
from jaxdepth.data.calib import normalised_intrinsics
from jaxdepth.data.superpixels import SuperpixelSettings, compute_superpixels
from jaxdepth.models import planes_net
from jaxdepth.objectives import planes as planes_obj
from jaxdepth.config import Config
from jaxdepth.methods.base import register
from jaxdepth.methods.monodepth2 import Monodepth2Method

log = logging.getLogger(__name__)


def superpixel_settings(cfg: Config) -> Optional[SuperpixelSettings]:
    """The superpixels a planes variant needs (None when it needs none: 3 channels, the
    Monodepth2 smoothness and no normal loss)."""
    p = cfg.planes
    needed = (p.input_channels != 3 or p.smoothness != "monodepth2"
              or (p.n2d and p.normal_loss_weight > 0))
    if cfg.loss.method != "planes" or not needed:
        return None
    return SuperpixelSettings(method=p.superpixel_method, scale=p.felzenszwalb_scale,
                              sigma=p.felzenszwalb_sigma, min_size=p.felzenszwalb_min_size,
                              n_segments=p.slic_segments, compactness=p.slic_compactness,
                              slic_sigma=p.slic_sigma)


@register("planes")
class PlanesMethod(Monodepth2Method):
    """Plane fitting; `predict` also returns the scale-0 plane coefficients ('coeffs'). The
    training pictures are Monodepth2's."""

    def build_model(self, cfg: Config):
        return planes_net.PlanesNet(
            frame_ids=tuple(cfg.data.frame_ids), num_layers=cfg.model.num_layers,
            pose_num_layers=cfg.model.pose_num_layers, scales=tuple(cfg.model.scales),
            in_channels=cfg.planes.input_channels, n2d=cfg.planes.n2d,
            min_depth=cfg.model.min_depth, max_depth=cfg.model.max_depth)

    def build_objective(self, cfg: Config):
        return planes_obj.make_objective(cfg)

    def _predict_fn(self, variables, image, K, superpixels):
        cfg = self.cfg
        disps, coeffs = self.model.apply(variables, image, K, superpixels, train=False,
                                         method="predict_depth")
        disp, depth = geometry.disp_to_depth(disps[0], cfg.model.min_depth, cfg.model.max_depth)
        out = {"disp": disp, "depth": depth}
        if coeffs:
            out["coeffs"] = coeffs[0]
        return out

    def predict(self, variables, images, K=None, superpixels=None) -> dict:
        """images (B, H, W, 3) -> dict of numpy maps: 'disp', 'depth' (B, H, W, 1) and, with
        N2D, 'coeffs' (B, H, W, 3).

        K (B, 3, 3) defaults to Monodepth2's normalised KITTI intrinsics at (W, H) (exact for
        the synthetic data). Superpixels (B, H, W), when the input needs them and none are
        given, are computed here at the prediction resolution, whereas the loaders compute them
        at the native resolution: pass the loader's for the exact training input.
        """
        images = np.asarray(images, np.float32)
        b, h, w, _ = images.shape
        if K is None:
            K = np.broadcast_to(normalised_intrinsics(w, h).astype(np.float32), (b, 3, 3))
        if superpixels is None and self.cfg.planes.input_channels != 3:
            if not getattr(self, "_warned", False):
                log.warning("planes: no superpixels given; computing them at the prediction "
                            "size %dx%d (training computed them at the native size)", w, h)
                self._warned = True
            settings = superpixel_settings(self.cfg)
            superpixels = np.stack([compute_superpixels(
                np.clip(im * 255.0 + 0.5, 0, 255).astype(np.uint8), settings) for im in images])
        sp = None if superpixels is None else jnp.asarray(superpixels, jnp.int32)
        out = self._predict(variables, jnp.asarray(images), jnp.asarray(K, jnp.float32), sp)
        return {k: np.asarray(v) for k, v in out.items()}

    def load_pretrained(self, state, cfg: Config, teacher=None):
        """ImageNet weights into both encoders; conv1's extra input channels start at zero."""
        if not cfg.model.weights_init:
            return state
        return planes_net.apply_imagenet_weights(state, cfg.model.weights_init,
                                                 cfg.planes.input_channels)

    def loader_options(self) -> dict:
        settings = superpixel_settings(self.cfg)
        return {} if settings is None else {"superpixels": settings}

    def predict_batch(self, variables, batch) -> dict:
        """Validation and evaluation predict with the batch's own K and superpixels (cached
        or computed at the native size, as in training)."""
        return self.predict(variables, batch.images[:, 0], batch.K, batch.superpixels)
