"""``--method monodepth2``: Monodepth2 (Godard et al., ICCV 2019), the base of the method
families built on its network layout (VDN, the uncertainty baselines, planes).

The network is `jaxdepth.models.monodepth2_net.Monodepth2Net` (depth network, pose network or
ground-truth poses), the objective `jaxdepth.objectives.monodepth2.make_objective`;
`predict` converts the scale-0 sigmoid disparity to Monodepth2's scaled disparity and depth,
and the training pictures show that disparity and the automask.
"""
from __future__ import annotations

import functools

from flax import linen as nn

from jaxdepth import geometry, photometric
from jaxdepth.config import Config, replace
from jaxdepth.methods.base import Method, register
from jaxdepth.models.layers import restoring_sigmoid
from jaxdepth.models.monodepth2_net import Monodepth2Net
from jaxdepth.models.pretrained import apply_imagenet_weights
from jaxdepth.objectives import monodepth2 as md2


def init_depth_bias(cfg: Config):
    """The disparity head's initial bias for --init_depth (None: the default initialisation)."""
    m = cfg.model
    return geometry.depth_to_logit(m.init_depth, m.min_depth, m.max_depth) if m.init_depth \
        else None


def disp_activation(cfg: Config):
    """The disparity heads' activation: the sigmoid, or with --disp_restoring_bound the
    sigmoid whose saturated logits keep a gradient back toward range."""
    m = cfg.model
    if not m.disp_restoring_bound:
        return nn.sigmoid
    return functools.partial(restoring_sigmoid, bound=m.disp_restoring_bound,
                             strength=m.disp_restoring_strength)


def restoring_hint(heads: str = "") -> str:
    """The collapse warning's pointer to --disp_restoring_bound (`heads`: whose heads, for a
    method with more than one network)."""
    return ("From random weights, --disp_restoring_bound=12 keeps a gradient back from the "
            f"depth bounds{' in ' + heads if heads else ''} (README, \"Depth at a bound\").")


def weights_folder_config(info: dict) -> Config:
    """The Config of a Monodepth2 weights folder (`models.pretrained.load_monodepth2_folder`'s
    dict): its network at the training size stored with it, Monodepth2's depth range
    0.1 .. 100, ground-truth poses when the folder has no pose network."""
    pose = info["pose_num_layers"]
    return replace(Config(), data=dict(height=info["height"], width=info["width"]),
                   model=dict(num_layers=info["num_layers"], pose_num_layers=pose or 18,
                              scales=info["scales"], pose_source="net" if pose else "gt",
                              min_depth=0.1, max_depth=100.0),
                   loss=dict(method="monodepth2"))


@register("monodepth2")
class Monodepth2Method(Method):
    """Monodepth2; the methods that keep its network layout (depth and pose encoders) and its
    pictures subclass it."""

    def build_model(self, cfg: Config):
        m = cfg.model
        return Monodepth2Net(frame_ids=tuple(cfg.data.frame_ids), num_layers=m.num_layers,
                             pose_num_layers=m.pose_num_layers, scales=tuple(m.scales),
                             pose_net=m.pose_source == "net", head_bias=init_depth_bias(cfg),
                             activation=disp_activation(cfg))

    def build_objective(self, cfg: Config):
        return md2.make_objective(cfg)

    def collapse_hint(self) -> str:
        # the methods whose depth heads are Monodepth2's sigmoids (VDN has its own hint)
        if (self.cfg.loss.method not in ("monodepth2", "photometric_uncertainty")
                or self.cfg.model.disp_restoring_bound):
            return ""
        return restoring_hint()

    def load_pretrained(self, state, cfg: Config, teacher=None):
        """Replaces both encoders' parameters with ImageNet weights from --weights_init."""
        if not cfg.model.weights_init:
            return state
        return apply_imagenet_weights(state, cfg.model.weights_init,
                                      num_layers=cfg.model.num_layers,
                                      pose_num_layers=cfg.model.pose_num_layers)

    def _predict_fn(self, variables, image):
        cfg = self.cfg
        sig = self.model.apply(variables, image, train=False, method="predict_depth")[0]
        disp, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
        return {"disp": disp, "depth": depth}

    def _visualize_fn(self, variables, batch):
        cfg = self.cfg
        outputs = self.model.apply(variables, batch, train=False)
        sig = outputs.disps[0]
        _, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
        T = md2.POSE_SOURCES[cfg.model.pose_source](outputs, batch, cfg.data.frame_ids)
        reproj = md2.reprojection_errors(batch.images, depth, batch.K, T, cfg.loss.ssim_alpha,
                                         geometry.SAMPLING[cfg.loss.sampling])
        ident = md2.identity_errors(batch.images, cfg.loss.ssim_alpha)
        _, mask = photometric.min_reprojection(reproj, ident if cfg.loss.automask else None)
        return {"disparity": sig[..., 0], "automask": mask[..., 0]}
