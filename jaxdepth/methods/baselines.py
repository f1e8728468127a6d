"""VDN's uncertainty baselines as training methods (``--method``):

    photometric_uncertainty   learned scale on the photometric error (VDN Eq. 3)
    discrete                  N-bin disparity volume (``--num_bins``), expectation + variance
    self_teaching             student regressing a Monodepth2 teacher (``--teacher_checkpoint``)
                              with a Laplacian log-likelihood

Every method's `predict` returns 'disp' (scaled disparity whose inverse is the point
estimate), 'depth' and 'uncertainty' (B, H, W, 1), as VDN's (`jaxdepth.methods.vdn`) does.
"""
from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth import geometry
from jaxdepth.config import Config, ConfigError
from jaxdepth.methods.base import Method, register
from jaxdepth.methods.monodepth2 import Monodepth2Method, disp_activation, init_depth_bias
from jaxdepth.models.convert import load_variables
from jaxdepth.models.pretrained import graft
from jaxdepth.models.vdn_net import DiscreteDispNet, SelfTeachingNet, VDNNet
from jaxdepth.objectives import discrete, photometric_uncertainty as pu, self_teaching


def _predict_with_log_scale(method, variables, image) -> dict:
    """Eval outputs of a network whose second head is a log scale (photometric or Laplacian):
    the scale itself is the uncertainty."""
    m = method.cfg.model
    sig, log_scale = method.model.apply(variables, image, train=False,
                                        method="predict_posterior")
    disp, depth = geometry.disp_to_depth(sig, m.min_depth, m.max_depth)
    return {"disp": disp, "depth": depth, "uncertainty": jnp.exp(log_scale)}


@register("photometric_uncertainty")
class PhotometricUncertaintyMethod(Monodepth2Method):
    """Monodepth2 + a learned per-pixel scale on its photometric error (VDN Eq. 3)."""

    def build_model(self, cfg: Config):
        return VDNNet(frame_ids=tuple(cfg.data.frame_ids), num_layers=cfg.model.num_layers,
                      pose_num_layers=cfg.model.pose_num_layers, scales=tuple(cfg.model.scales),
                      num_pseudo_inputs=0, second_activation=pu.clip_log_scale,
                      pose_net=cfg.model.pose_source == "net", head_bias=init_depth_bias(cfg),
                      activation=disp_activation(cfg))

    def build_objective(self, cfg: Config):
        return pu.make_objective(cfg)

    def _predict_fn(self, variables, image):
        return _predict_with_log_scale(self, variables, image)

    def _visualize_fn(self, variables, batch):
        sig, log_scale = self.model.apply(variables, batch.images_aug[:, 0], train=False,
                                          method="predict_posterior")
        return {"disparity": sig[..., 0], "photometric_scale": log_scale[..., 0]}


@register("discrete")
class DiscreteMethod(Monodepth2Method):
    """Discrete disparity volume (Johnston & Carneiro): softmax over `num_bins` bins."""

    def build_model(self, cfg: Config):
        m = cfg.model
        bias = None
        if m.init_depth:    # the bins' logits whose softmax mean is --init_depth's disparity
            logit = geometry.depth_to_logit(m.init_depth, m.min_depth, m.max_depth)
            bias = discrete.mean_logits(cfg.vdn.num_bins, 1.0 / (1.0 + math.exp(-logit)))
        return DiscreteDispNet(activation=discrete.moments_head(cfg.vdn.num_bins),
                               num_bins=cfg.vdn.num_bins, frame_ids=tuple(cfg.data.frame_ids),
                               num_layers=m.num_layers, pose_num_layers=m.pose_num_layers,
                               scales=tuple(m.scales), pose_net=m.pose_source == "net",
                               head_bias=bias)

    def build_objective(self, cfg: Config):
        return discrete.make_objective(cfg)

    def _predict_fn(self, variables, image):
        m = self.cfg.model
        moments = self.model.apply(variables, image, train=False, method="predict_depth")
        disp, depth = geometry.disp_to_depth(moments[..., :1], m.min_depth, m.max_depth)
        span = 1.0 / m.min_depth - 1.0 / m.max_depth
        return {"disp": disp, "depth": depth, "uncertainty": moments[..., 1:] * span ** 2}

    def _visualize_fn(self, variables, batch):
        moments = self.model.apply(variables, batch.images_aug[:, 0], train=False,
                                   method="predict_depth")
        return {"disparity": moments[..., 0], "disparity_variance": moments[..., 1]}


def _copy_present(target, source, where):
    """A copy of `target` whose leaves are taken from `source` (which may hold more, e.g. the
    teacher's unused decoder heads); every leaf of `target` must be in `source`, same shape."""
    out = {}
    for k, t in target.items():
        if k not in source:
            raise ConfigError(f"{where}/{k}: missing in the teacher checkpoint (architecture "
                              "mismatch)")
        if isinstance(t, dict):
            out[k] = _copy_present(t, source[k], f"{where}/{k}")
        else:
            v = np.asarray(source[k])
            if tuple(v.shape) != tuple(t.shape):
                raise ConfigError(f"{where}/{k}: shape {v.shape} in the teacher, {t.shape} in "
                                  "the model")
            out[k] = jax.device_put(v.astype(t.dtype), t.sharding)
    return out


@register("self_teaching")
class SelfTeachingMethod(Method):
    """Student regressing a trained Monodepth2 teacher with a Laplacian likelihood."""

    def build_model(self, cfg: Config):
        # The teacher has the student's --num_layers (checked leaf by leaf when it is loaded).
        return SelfTeachingNet(num_layers=cfg.model.num_layers,
                               teacher_num_layers=cfg.model.num_layers,
                               scales=tuple(cfg.model.scales),
                               second_activation=pu.clip_log_scale,
                               head_bias=init_depth_bias(cfg))

    def build_objective(self, cfg: Config):
        return self_teaching.make_objective(cfg)

    def teacher_checkpoint(self, cfg: Config) -> str:
        """--teacher_checkpoint, which must exist (ConfigError naming the flag otherwise)."""
        path = cfg.vdn.teacher_checkpoint
        if not path or not os.path.exists(path):
            raise ConfigError(f"--teacher_checkpoint={path}: --method=self_teaching needs a "
                              "trained Monodepth2 run directory or checkpoint folder")
        return path

    def load_pretrained(self, state, cfg: Config, teacher=None):
        """The teacher's depth network (`teacher`: the (config, variables) restored from
        --teacher_checkpoint, required) and, with --weights_init, ImageNet weights in the
        student's encoder."""
        where = self.teacher_checkpoint(cfg)
        if teacher is None:
            raise TypeError("self_teaching: load_pretrained needs `teacher`, the (config, "
                            f"variables) restored from --teacher_checkpoint={where}")
        if cfg.model.weights_init:
            enc = load_variables(cfg.model.weights_init)
            params, stats = dict(state["params"]), dict(state["batch_stats"])
            params["depth"] = {**params["depth"], "encoder": graft(
                params["depth"]["encoder"], enc["params"], cfg.model.weights_init)}
            if enc.get("batch_stats"):
                stats["depth"] = {**stats["depth"], "encoder": graft(
                    stats["depth"]["encoder"], enc["batch_stats"], cfg.model.weights_init)}
            state = {**state, "params": params, "batch_stats": stats}
        tcfg, tvars = teacher
        if tcfg.loss.method != "monodepth2":
            raise ConfigError(f"--teacher_checkpoint={where}: a {tcfg.loss.method} run; the "
                              "teacher must be monodepth2")
        params = {**state["params"], "teacher": _copy_present(
            state["params"]["teacher"], tvars["params"]["depth"], where)}
        stats = {**state["batch_stats"], "teacher": _copy_present(
            state["batch_stats"]["teacher"], tvars["batch_stats"]["depth"], where)}
        return {**state, "params": params, "batch_stats": stats}

    def _predict_fn(self, variables, image):
        return _predict_with_log_scale(self, variables, image)

    def _visualize_fn(self, variables, batch):
        out = self.model.apply(variables, batch, train=False)
        return {"disparity": out.disps[0][..., 0], "teacher": out.teacher_disp[..., 0],
                "laplacian_scale": out.log_scales[0][..., 0]}
