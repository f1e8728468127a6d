"""``--method manydepth``: multi-frame depth with an adaptive cost volume (Watson et al., CVPR 2021).

The network (`jaxdepth.models.manydepth_net.ManyDepthNet`) holds the single-frame teacher,
the pose network and the multi-frame network; the objective is
`jaxdepth.objectives.manydepth.manydepth_loss`. Freezing (``--freeze_teacher_epoch``) is
part of the optimiser: from update number freeze_teacher_epoch * steps_per_epoch on, the
teacher's and the pose network's updates are exactly zero (`freeze_after`), and the network
stops moving its adaptive depth range at the same count. From that step on the train step
is recompiled with the teacher's and the pose network's BatchNorm in eval mode (running
statistics, no longer updated), as the reference puts the frozen networks in eval mode.
The network also draws the lookup-frame augmentation (static camera / missing frame, from
the train step's key) and moves the depth range; the freeze is this module's.

`predict` is the single-frame teacher (what a test frame without a previous frame gets);
`predict_multi` the multi-frame network on a (target, previous frame, K) triple.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxdepth import geometry
from jaxdepth.config import Config
from jaxdepth.methods.base import Method, make_optimizer, register
from jaxdepth.methods.monodepth2 import disp_activation, restoring_hint
from jaxdepth.models.convert import load_variables
from jaxdepth.models.manydepth_net import NEVER, ManyDepthNet
from jaxdepth.models.pretrained import apply_imagenet_weights, graft
from jaxdepth.objectives import manydepth as md_obj

# Top-level parameter groups frozen with the teacher.
FROZEN_GROUPS = ("depth", "pose")


class FreezeState(NamedTuple):
    count: jax.Array


def freeze_after(num_updates: int, groups=FROZEN_GROUPS) -> optax.GradientTransformation:
    """Zeroes the updates of the top-level parameter groups `groups` from update number
    `num_updates` (0-based) on; other parameters are untouched. Chained after Adam, so the
    frozen parameters stay bit-identical (their Adam moments keep running, unused)."""

    def init(params):
        del params
        return FreezeState(jnp.zeros((), jnp.int32))

    def update(updates, state, params=None):
        del params
        frozen = state.count >= num_updates

        def one(path, u):
            if str(getattr(path[0], "key", "")) in groups:
                return jnp.where(frozen, jnp.zeros_like(u), u)
            return u

        updates = jax.tree_util.tree_map_with_path(one, updates)
        return updates, FreezeState(optax.safe_increment(state.count))

    return optax.GradientTransformation(init, update)


def freeze_step(cfg: Config, steps_per_epoch: int) -> int:
    """First optimiser update at which the teacher and the pose network are frozen."""
    epoch = cfg.multiframe.freeze_teacher_epoch
    if epoch >= cfg.optim.num_epochs:
        return NEVER
    return epoch * steps_per_epoch


@register("manydepth")
class ManyDepthMethod(Method):
    """ManyDepth: cost-volume multi-frame network + jointly trained single-frame teacher."""

    multiframe = True

    def build_model(self, cfg: Config, freeze: int = NEVER):
        m, mf = cfg.model, cfg.multiframe
        return ManyDepthNet(
            frame_ids=tuple(cfg.data.frame_ids), num_layers=m.num_layers,
            pose_num_layers=m.pose_num_layers, scales=tuple(m.scales), min_depth=m.min_depth,
            max_depth=m.max_depth, num_depth_bins=mf.num_depth_bins,
            hypotheses_per_step=mf.hypotheses_per_step,
            matching_border=mf.matching_border, depth_bin_momentum=mf.depth_bin_momentum,
            depth_range_percentile=mf.depth_range_percentile,
            min_depth_bin_init=mf.min_depth_bin_init, max_depth_bin_init=mf.max_depth_bin_init,
            static_camera_prob=mf.static_camera_prob, missing_frame_prob=mf.missing_frame_prob,
            freeze_step=freeze, activation=disp_activation(cfg))

    def build_objective(self, cfg: Config):
        return md_obj.make_objective(cfg)

    def collapse_hint(self) -> str:
        if self.cfg.model.disp_restoring_bound:
            return ""
        return restoring_hint("both networks' heads")

    def make_optimizer(self, cfg: Config, steps_per_epoch: int):
        """Adam with the step decay, then `freeze_after`; also rebinds the model so that its
        depth range freezes at the same update count."""
        base, schedule = make_optimizer(cfg, steps_per_epoch)
        at = freeze_step(cfg, steps_per_epoch)
        self.model = self.build_model(cfg, freeze=at)
        return optax.chain(base, freeze_after(at)), schedule

    def train_phases(self, steps_per_epoch: int):
        """The base phases up to the freeze, then the frozen phase: the same objective as the
        phase it interrupts, the network with `frozen_eval` (eval-mode teacher and pose)."""
        phases = super().train_phases(steps_per_epoch)
        at = freeze_step(self.cfg, steps_per_epoch)
        if at == NEVER:
            return phases
        active = [p for p in phases if p[0] <= at][-1][2]
        frozen = self.model.clone(frozen_eval=True)
        return [p for p in phases if p[0] < at] + [(at, frozen, active)] + \
            [(first, frozen, objective) for first, _, objective in phases if first > at]

    def _phase_notes(self, first: int, steps_per_epoch: int) -> list[str]:
        notes = super()._phase_notes(first, steps_per_epoch)
        at = freeze_step(self.cfg, steps_per_epoch)
        if first >= at:
            notes.append("teacher and pose network frozen" if first == at else "")
        return notes

    def load_pretrained(self, state, cfg: Config, teacher=None):
        """ImageNet weights into the teacher, pose and multi-frame encoders (--weights_init
        FILE.npz; conv1 .. layer4 of the matching encoder, reduce_conv keeps its init)."""
        if not cfg.model.weights_init:
            return state
        state = apply_imagenet_weights(state, cfg.model.weights_init)
        enc = load_variables(cfg.model.weights_init)
        where = f"{cfg.model.weights_init}:multi_encoder"
        params = {**state["params"], "multi_encoder": graft(
            state["params"]["multi_encoder"], enc["params"], where)}
        stats = dict(state["batch_stats"])
        if enc.get("batch_stats"):
            stats["multi_encoder"] = graft(stats["multi_encoder"], enc["batch_stats"], where)
        return {**state, "params": params, "batch_stats": stats}

    def _predict_fn(self, variables, image):
        cfg = self.cfg
        sig = self.model.apply(variables, image, train=False, method="predict_depth")[0]
        disp, depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
        return {"disp": disp, "depth": depth}

    def _predict_multi_fn(self, variables, target, lookup, K):
        cfg = self.cfg
        disps, argmin, observed = self.model.apply(variables, target, lookup, K, train=False,
                                                   method="predict_multi")
        disp, depth = geometry.disp_to_depth(disps[0], cfg.model.min_depth, cfg.model.max_depth)
        return {"disp": disp, "depth": depth, "argmin_depth": argmin, "observed": observed}

    def predict_multi(self, variables, target, lookup, K) -> dict:
        """target, lookup (previous frame): (B, H, W, 3), K: (B, 3, 3) at that size -> dict
        of numpy maps: 'disp', 'depth' (B, H, W, 1), 'argmin_depth', 'observed'
        (B, H/4, W/4, 1)."""
        if not hasattr(self, "_predict_multi"):
            self._predict_multi = jax.jit(self._predict_multi_fn)
        out = self._predict_multi(variables, jnp.asarray(target), jnp.asarray(lookup),
                                  jnp.asarray(K, jnp.float32))
        return {k: np.asarray(v) for k, v in out.items()}

    def _visualize_fn(self, variables, batch):
        cfg = self.cfg
        out = self.model.apply(variables, batch, train=False)
        h, w = batch.images.shape[2:4]
        mask = md_obj.multi_frame_mask(out, h, w, cfg.model.min_depth, cfg.model.max_depth)
        argmin = out.argmin_depth[..., 0]
        return {"disparity": out.disps[0][..., 0], "teacher": out.teacher_disps[0][..., 0],
                "cost_volume_argmin": 1.0 / argmin, "consistency_mask": mask[..., 0]}

    def _validation_depth(self, variables, batch):
        """Validation scores the multi-frame network, frame -1 as the lookup frame."""
        j = list(self.cfg.data.frame_ids).index(-1)
        return self.predict_multi(variables, batch.images[:, 0], batch.images[:, j],
                                  batch.K)["depth"]
