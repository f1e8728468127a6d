"""The small pose CNN of Zhou et al. ("Unsupervised learning of depth and ego-motion from
video", CVPR 2017), Monodepth2's `--pose_model_type posecnn` alternative to the separate
ResNet pose encoder.

A frame pair (B, H, W, 6) goes through seven stride-2 convolutions (16, 32, 64, 128, 256,
256, 256 channels; kernels 7, 5, 3, 3, 3, 3, 3; zero padding k // 2; ReLU), a 1x1
convolution to 6 N channels, a spatial mean and the same 0.01 output scale as the ResNet pose
decoder. No batch normalisation, so it has no `batch_stats` and trains well from random
initialisation: about a tenth of the ResNet-18 pose encoder's cost at 192 x 640.

Inputs are standardised as the ResNet encoder's, (x - 0.45) / 0.225.
"""
from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp
from flax import linen as nn

from jaxdepth.models.layers import conv

CHANNELS = (16, 32, 64, 128, 256, 256, 256)
KERNELS = (7, 5, 3, 3, 3, 3, 3)
POSE_SCALE = 0.01


class PoseCNN(nn.Module):
    """(B, H, W, 3 F) frames -> (axisangle (B, N, 3), translation (B, N, 3)), scaled by 0.01.

    N = num_frames_to_predict_for; the 6 N output channels are read as N groups of
    (axisangle, translation), as the ResNet pose decoder's.
    """

    num_frames_to_predict_for: int = 1

    @nn.compact
    def __call__(self, frames, train: bool = False) -> Tuple[jax.Array, jax.Array]:
        del train  # no batch statistics
        if frames.ndim != 4 or frames.shape[-1] % 3:
            raise ValueError(f"PoseCNN: expects (B, H, W, 3 F) frames, got {frames.shape}")
        x = (frames - 0.45) / 0.225
        for i, (c, k) in enumerate(zip(CHANNELS, KERNELS)):
            x = nn.relu(conv(x, c, k, strides=2, padding=k // 2, name=f"conv{i}"))
        n = self.num_frames_to_predict_for
        x = conv(x, 6 * n, 1, name="pose_conv")
        x = POSE_SCALE * jnp.mean(x, axis=(1, 2)).reshape(-1, n, 6)
        return x[..., :3], x[..., 3:]
