"""Monodepth2's pose decoder: encoder features -> per-frame axis-angle and translation.

Parameter tree (torch names in Monodepth2's `pose.pth`, see `jaxdepth.models.convert`):

    squeeze/{kernel,bias}   net.0.{weight,bias}   1x1, C_last -> 256
    pose_0/{kernel,bias}    net.1.{weight,bias}   3x3 pad 1, 256 * num_input_features -> 256
    pose_1/{kernel,bias}    net.2.{weight,bias}   3x3 pad 1, 256 -> 256
    pose_2/{kernel,bias}    net.3.{weight,bias}   1x1, 256 -> 6 * num_frames_to_predict_for
"""
from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp
from flax import linen as nn

from jaxdepth.models.layers import conv, torch_default_bias_init, torch_default_kernel_init

# Monodepth2 scales the raw pose output by 0.01 so that the initial motion is near identity.
_POSE_SCALE = 0.01


class PoseDecoder(nn.Module):
    """Relative pose from `num_input_features` encoder outputs.

    __call__(features): `features` is a sequence of `num_input_features` encoder outputs
    (each a tuple of 5 maps, only the last, (B, h, w, C), is used); a single encoder output
    (a tuple of arrays) is accepted when num_input_features == 1. Returns
    (axisangle (B, N, 3), translation (B, N, 3)), N = num_frames_to_predict_for, both already
    multiplied by 0.01. The 6 N channels are read as N groups of (axisangle, translation).
    """
    num_input_features: int = 1
    num_frames_to_predict_for: int = 2

    @nn.compact
    def __call__(self, features) -> Tuple[jax.Array, jax.Array]:
        if len(features) and hasattr(features[0], "ndim"):
            features = [features]  # one encoder output given directly
        if len(features) != self.num_input_features:
            raise ValueError(f"PoseDecoder: expects {self.num_input_features} encoder outputs "
                             f"(num_input_features), got {len(features)}")
        last = [f[-1] for f in features]
        for k, f in enumerate(last):
            if f.ndim != 4 or f.shape != last[0].shape:
                raise ValueError(f"PoseDecoder: last feature of input {k} has shape {f.shape}; "
                                 f"all must be (B, h, w, C) and equal, first is {last[0].shape}")
        # One squeeze conv shared by all inputs, as in Monodepth2.
        squeeze = nn.Conv(256, (1, 1), name="squeeze", kernel_init=torch_default_kernel_init,
                          bias_init=torch_default_bias_init(last[0].shape[-1]))
        x = jnp.concatenate([nn.relu(squeeze(f)) for f in last], axis=-1)
        x = nn.relu(conv(x, 256, 3, padding=1, name="pose_0"))
        x = nn.relu(conv(x, 256, 3, padding=1, name="pose_1"))
        n = self.num_frames_to_predict_for
        x = conv(x, 6 * n, 1, name="pose_2")
        x = _POSE_SCALE * jnp.mean(x, axis=(1, 2)).reshape(-1, n, 6)
        return x[..., :3], x[..., 3:]

