"""``--method vdn``: Variational Depth Networks (VDN §3.2), a truncated-normal posterior over
disparity trained with the ELBO, with the VampPrior (``--prior=vamp``, K =
``--num_pseudo_inputs``) or the fixed TN(0.5, 2.0) prior (``--prior=fixed``). Its
uncertainty baselines are in `jaxdepth.methods.baselines`.

`predict` returns 'disp' (scaled disparity whose inverse is the point estimate), 'depth',
'uncertainty' (B, H, W, 1), 'scale' (the disparity scale map sigma) and 'loc' (its location
mu). The depth is the mode of 1 / x (`truncnorm.depth_mode`, VDN Eq. 8; ``--point_estimate``
chooses the median or 1 / mu instead, `truncnorm.DEPTH_POINT_ESTIMATES`) and the uncertainty
the sample variance of 1 / x over ``--num_test_samples`` samples drawn with a fixed key
(evaluation is deterministic).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdepth import geometry, truncnorm
from jaxdepth.config import Config
from jaxdepth.methods.base import register
from jaxdepth.methods.monodepth2 import Monodepth2Method, disp_activation, init_depth_bias
from jaxdepth.models.vdn_net import VDNNet
from jaxdepth.objectives import vdn

# Key of the test-time posterior samples: fixed, so that evaluation is reproducible.
TEST_SAMPLE_SEED = 0


@register("vdn")
class VDNMethod(Monodepth2Method):
    """Variational Depth Networks (VDN §3.2)."""

    def build_model(self, cfg: Config):
        k = cfg.vdn.num_pseudo_inputs if cfg.vdn.prior == "vamp" else 0
        return VDNNet(frame_ids=tuple(cfg.data.frame_ids), num_layers=cfg.model.num_layers,
                      pose_num_layers=cfg.model.pose_num_layers, scales=tuple(cfg.model.scales),
                      num_pseudo_inputs=k, second_activation=vdn.scale_head(cfg),
                      pose_net=cfg.model.pose_source == "net", head_bias=init_depth_bias(cfg),
                      activation=disp_activation(cfg))

    def build_objective(self, cfg: Config):
        return vdn.make_objective(cfg)

    def _predict_fn(self, variables, image):
        m = self.cfg.model
        sig, scale = self.model.apply(variables, image, train=False, method="predict_posterior")
        loc, _ = geometry.disp_to_depth(sig, m.min_depth, m.max_depth)
        low, high = vdn.disparity_bounds(m.min_depth, m.max_depth)
        estimate = truncnorm.DEPTH_POINT_ESTIMATES[self.cfg.vdn.point_estimate]
        depth = estimate(loc, scale, m.min_depth, m.max_depth)
        x = truncnorm.sample(jax.random.key(TEST_SAMPLE_SEED), loc, scale, low, high,
                             self.cfg.vdn.num_test_samples)
        # Sample variance (ddof = 1) of depth; jnp.var is two-pass (no E[d^2] - E[d]^2).
        n = self.cfg.vdn.num_test_samples
        var = jnp.var(1.0 / x, axis=0) * (n / max(n - 1, 1))
        return {"disp": 1.0 / depth, "depth": depth, "uncertainty": var, "scale": scale,
                "loc": loc}

    def _validation_depths(self, variables, batch) -> dict:
        """The point estimate, and 1 / location beside it ('abs_rel_location' in the val
        logs): a mode that drifts near as the scale grows shows as the two parting."""
        pred = self.predict_batch(variables, batch)
        out = {"": pred["depth"]}
        if self.cfg.vdn.point_estimate != "location":
            m = self.cfg.model
            out["location"] = truncnorm.depth_at_location(pred["loc"], None, m.min_depth,
                                                          m.max_depth)
        return out

    def collapse_hint(self) -> str:
        vamp = (" With --prior=vamp, --prior_fixed_weight=0.1 bounds the KL whose gradient "
                "drives it (README, \"VDN's VampPrior\")." if self.cfg.vdn.prior == "vamp"
                and not self.cfg.vdn.prior_fixed_weight else "")
        return (f"bin/probe_posterior.py --checkpoint={self.cfg.run.run_dir} shows where the "
                "posterior's location, scale and logits sit." + vamp)

    def _visualize_fn(self, variables, batch):
        sig, scale = self.model.apply(variables, batch.images_aug[:, 0], train=False,
                                      method="predict_posterior")
        return {"disparity": sig[..., 0], "disparity_scale": scale[..., 0]}
