"""Networks of VDN and its uncertainty baselines, built from Monodepth2's parts.

    TwoHeadDepthNet   ResNet encoder + the location decoder (sigmoid disparity, Monodepth2's
                      head) + a second `DepthDecoder` of the same architecture whose head has
                      a different activation (VDN: linear clipped to [1e-6, 3]; the
                      photometric-uncertainty and self-teaching baselines: a log scale)
    VDNNet            TwoHeadDepthNet + Monodepth2's pose network + the VampPrior
                      pseudo-images (K learnable images run through the same depth network
                      in the same apply); also the photometric-uncertainty network (K = 0)
    DiscreteDispNet   Monodepth2's depth net with an N-channel head reduced to [E, Var]
                      + pose network (discrete-disparity baseline)
    SelfTeachingNet   student TwoHeadDepthNet + a frozen Monodepth2 teacher `DepthNet`

Parameter trees keep Monodepth2's names (`depth/encoder`, `depth/decoder`, `pose/...`), so
`--weights_init` grafts ImageNet or Monodepth2 weights into them unchanged.

BatchNorm and the pseudo-inputs: the pseudo-image pass always uses the running averages
(`train=False`), also inside a training step. Reasons: (1) the pseudo-images start as flat
colours, whose batch statistics are degenerate (near-zero spatial variance, so train-mode
BatchNorm would divide by ~sqrt(eps) and amplify noise by ~300x); (2) the prior is then the
posterior the deployed (eval-mode) network assigns to the pseudo-images; (3) the running
statistics stay those of real images, so evaluation is not polluted by 20 synthetic inputs
per step, and the real batch's normalisation does not depend on K. Gradients still flow
through the eval-mode affine normalisation into the shared weights and the pseudo-images.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxdepth.models.depth_decoder import DepthDecoder
from jaxdepth.models.monodepth2_net import (DepthNet, PoseNet, encoder_channels,
                                            source_frame_poses)
from jaxdepth.models.resnet import ResnetEncoder
from jaxdepth.models.outputs import (DepthPoseOutputs, SelfTeachingOutputs, VDNOutputs,
                                     clip_scale)


def flat_colour_init(key, shape, dtype=jnp.float32):
    """(K, H, W, 3) pseudo-images: one uniform random colour per image broadcast over H x W
    (VDN §4.1)."""
    k = shape[0]
    colours = jax.random.uniform(key, (k, 1, 1, shape[-1]), dtype)
    return jnp.broadcast_to(colours, shape).astype(dtype)


class PseudoInputs(nn.Module):
    """The VampPrior's K learnable pseudo-images, a parameter 'images' (K, H, W, C) created
    at the size of the first input seen (the training size)."""

    num: int = 20
    channels: int = 3

    @nn.compact
    def __call__(self, height: int, width: int):
        return self.param("images", flat_colour_init, (self.num, height, width, self.channels))


class TwoHeadDepthNet(nn.Module):
    """Image (B, H, W, 3) in [0, 1] -> (sigmoid disparities, second-head outputs), each a
    tuple over `scales` of (B, H / 2^s, W / 2^s, 1)."""

    num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    second_activation: Callable = clip_scale
    head_bias: Optional[float] = None  # initial location-head bias (`geometry.depth_to_logit`)
    activation: Callable = nn.sigmoid  # the location heads' (`layers.restoring_sigmoid`)

    @nn.compact
    def __call__(self, x, train: bool = False):
        feats = ResnetEncoder(num_layers=self.num_layers, name="encoder")(x, train=train)
        ch = encoder_channels(self.num_layers)
        disps = DepthDecoder(num_ch_enc=ch, scales=tuple(self.scales), head_bias=self.head_bias,
                             activation=self.activation, name="decoder")(feats)
        second = DepthDecoder(num_ch_enc=ch, scales=tuple(self.scales),
                              activation=self.second_activation, name="scale_decoder")(feats)
        return tuple(disps), tuple(second)


class VDNNet(nn.Module):
    """VDN: posterior location / scale of frame 0, poses of frame_ids[1:], and (K > 0) the
    posterior of each pseudo-image. `apply(variables, batch, train=...)` reads
    `batch.images_aug` and returns `VDNOutputs`. pose_net=False (ground-truth poses): no
    pose branch, axisangle / translation are None."""

    frame_ids: Sequence[int] = (0, -1, 1)
    num_layers: int = 18
    pose_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    num_pseudo_inputs: int = 20
    second_activation: Callable = clip_scale
    pose_net: bool = True
    head_bias: Optional[float] = None
    activation: Callable = nn.sigmoid

    def setup(self):
        self.depth = TwoHeadDepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                                     second_activation=self.second_activation,
                                     head_bias=self.head_bias, activation=self.activation)
        if self.pose_net:
            self.pose = PoseNet(num_layers=self.pose_num_layers)
        if self.num_pseudo_inputs > 0:
            self.pseudo_inputs = PseudoInputs(num=self.num_pseudo_inputs)

    def __call__(self, batch, train: bool = False):
        images_aug = batch.images_aug
        disps, scales = self.depth(images_aug[:, 0], train=train)
        axisangle = translation = None
        if self.pose_net:
            axisangle, translation = source_frame_poses(self.pose, images_aug, self.frame_ids,
                                                        train)
        pseudo_disps = pseudo_scales = None
        if self.num_pseudo_inputs > 0:
            pseudo = self.pseudo_inputs(*images_aug.shape[2:4])
            # Running averages, never batch statistics (module docstring).
            pseudo_disps, pseudo_scales = self.depth(pseudo, train=False)
        return VDNOutputs(disps, scales, axisangle, translation, pseudo_disps, pseudo_scales)

    def predict_posterior(self, image, train: bool = False):
        """(B, H, W, 3) -> (sigmoid location, scale) at scale 0; the pose net is not run."""
        disps, scales = self.depth(image, train=train)
        return disps[0], scales[0]


class DiscreteDispNet(nn.Module):
    """Discrete disparity: Monodepth2's network whose depth head has `num_bins` channels and
    `activation` (logits -> (B, h, w, 2) [E, Var], `objectives.discrete.moments_head`)."""

    activation: Callable
    num_bins: int = 128
    frame_ids: Sequence[int] = (0, -1, 1)
    num_layers: int = 18
    pose_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    pose_net: bool = True   # False: ground-truth poses, no pose branch (translation None)
    head_bias: Optional[Tuple[float, ...]] = None  # initial logits of the bins (--init_depth)

    def setup(self):
        self.depth = DepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                              num_output_channels=self.num_bins, activation=self.activation,
                              head_bias=self.head_bias)
        if self.pose_net:
            self.pose = PoseNet(num_layers=self.pose_num_layers)

    def __call__(self, batch, train: bool = False):
        images_aug = batch.images_aug
        moments = self.depth(images_aug[:, 0], train=train)
        axisangle = translation = None
        if self.pose_net:
            axisangle, translation = source_frame_poses(self.pose, images_aug, self.frame_ids,
                                                        train)
        return DepthPoseOutputs(tuple(moments), axisangle, translation)

    def predict_depth(self, image, train: bool = False):
        """(B, H, W, 3) -> (B, H, W, 2) [E, Var] of the sigmoid disparity at scale 0."""
        return self.depth(image, train=train)[0]


class SelfTeachingNet(nn.Module):
    """Student (location + log-scale heads) and a Monodepth2 teacher depth net whose variables
    are loaded from a checkpoint and never trained (eval-mode BatchNorm, stop_gradient)."""

    num_layers: int = 18
    teacher_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    second_activation: Callable = clip_scale
    head_bias: Optional[float] = None  # the student's initial location-head bias

    def setup(self):
        self.depth = TwoHeadDepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                                     second_activation=self.second_activation,
                                     head_bias=self.head_bias)
        self.teacher = DepthNet(num_layers=self.teacher_num_layers, scales=(0,))

    def __call__(self, batch, train: bool = False):
        disps, log_scales = self.depth(batch.images_aug[:, 0], train=train)
        teacher = self.teacher(batch.images[:, 0], train=False)[0]
        return SelfTeachingOutputs(disps, log_scales, jax.lax.stop_gradient(teacher))

    def predict_posterior(self, image, train: bool = False):
        """(B, H, W, 3) -> (sigmoid disparity, log scale) at scale 0 (the teacher is not run)."""
        disps, log_scales = self.depth(image, train=train)
        return disps[0], log_scales[0]
