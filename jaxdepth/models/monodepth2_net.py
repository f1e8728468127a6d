"""Monodepth2's network pair as one Linen module: depth encoder + decoder, separate pose
encoder (6-channel ResNet on a frame pair) + pose decoder.

`apply(variables, batch, train=...)` reads ``batch.images_aug (B, F, H, W, 3)`` and returns
`DepthPoseOutputs`; the pose
encoder runs once per source pair, so with `mutable=['batch_stats']` its running statistics are
updated once per pair in frame order, as in the reference's sequential calls.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Union

import flax.linen as nn
import jax.numpy as jnp

from jaxdepth.models.depth_decoder import DepthDecoder
from jaxdepth.models.pose_cnn import PoseCNN
from jaxdepth.models.pose_decoder import PoseDecoder
from jaxdepth.models.resnet import ResnetEncoder
from jaxdepth.models.outputs import DepthPoseOutputs


def encoder_channels(num_layers: int) -> tuple:
    """Feature channels of the 5 ResNet stages (Monodepth2's `num_ch_enc`)."""
    return (64, 64, 128, 256, 512) if num_layers < 50 else (64, 256, 512, 1024, 2048)


class DepthNet(nn.Module):
    """Image (B, H, W, C) in [0, 1] -> tuple over scales of decoder outputs."""

    num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    in_channels: int = 3
    num_output_channels: int = 1
    activation: Callable = nn.sigmoid
    # Initial bias of the decoder heads (None: torch's), one value or one per channel.
    head_bias: Optional[Union[float, Tuple[float, ...]]] = None

    @nn.compact
    def __call__(self, x, train: bool = False):
        feats = ResnetEncoder(num_layers=self.num_layers, in_channels=self.in_channels,
                              name="encoder")(x, train=train)
        return DepthDecoder(num_ch_enc=encoder_channels(self.num_layers),
                            scales=tuple(self.scales),
                            num_output_channels=self.num_output_channels,
                            activation=self.activation, head_bias=self.head_bias,
                            name="decoder")(feats)


class PoseNet(nn.Module):
    """Frame pair (B, H, W, 6), temporally ordered -> (axisangle (B, 3), translation (B, 3)).

    num_layers 18 / 34 / 50: Monodepth2's separate ResNet pose encoder + pose decoder;
    0: the small PoseCNN (`jaxdepth.models.pose_cnn`, Monodepth2's posecnn option)."""

    num_layers: int = 18

    @nn.compact
    def __call__(self, pair, train: bool = False):
        if self.num_layers == 0:
            axisangle, translation = PoseCNN(num_frames_to_predict_for=1, name="cnn")(pair)
            return axisangle[:, 0], translation[:, 0]
        feats = ResnetEncoder(num_layers=self.num_layers, num_input_images=2,
                              name="encoder")(pair, train=train)
        axisangle, translation = PoseDecoder(num_input_features=1, num_frames_to_predict_for=2,
                                             name="decoder")([feats])
        return axisangle[:, 0], translation[:, 0]


def source_frame_poses(pose_net, images_aug, frame_ids, train):
    """Monodepth2's pose path: one pose-net call per source, temporally ordered pair.
    images_aug (B, F, H, W, 3) -> (axisangle (B, F-1, 3), translation (B, F-1, 3))."""
    target = images_aug[:, 0]
    axisangles, translations = [], []
    for j, fid in enumerate(frame_ids[1:], start=1):
        src = images_aug[:, j]
        pair = (src, target) if fid < 0 else (target, src)
        a, t = pose_net(jnp.concatenate(pair, axis=-1), train=train)
        axisangles.append(a)
        translations.append(t)
    return jnp.stack(axisangles, 1), jnp.stack(translations, 1)



class Monodepth2Net(nn.Module):
    """Depth of frame 0 and the poses of frame_ids[1:] relative to it.

    pose_net=False (ground-truth poses): no pose branch is built, so the variables have no
    'pose' entry, and the outputs' axisangle / translation are None."""

    frame_ids: Sequence[int] = (0, -1, 1)
    num_layers: int = 18
    pose_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    pose_net: bool = True
    head_bias: Optional[float] = None  # initial disparity-head bias (`geometry.depth_to_logit`)
    activation: Callable = nn.sigmoid  # the disparity heads' (`layers.restoring_sigmoid`)

    def setup(self):
        self.depth = DepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                              head_bias=self.head_bias, activation=self.activation)
        if self.pose_net:
            self.pose = PoseNet(num_layers=self.pose_num_layers)

    def __call__(self, batch, train: bool = False):
        images_aug = batch.images_aug
        target = images_aug[:, 0]
        disps = self.depth(target, train=train)
        if not self.pose_net:
            return DepthPoseOutputs(tuple(disps), None, None)
        axisangle, translation = source_frame_poses(self.pose, images_aug, self.frame_ids, train)
        return DepthPoseOutputs(tuple(disps), axisangle, translation)

    def predict_depth(self, image, train: bool = False):
        """(B, H, W, 3) -> tuple over scales of sigmoid disparity (the pose net is not run)."""
        return self.depth(image, train=train)
