"""The plane-fitting network (seed 003): Monodepth2's depth / pose pair with a 3-, 4- or
6-channel depth input and, with Normal-to-Depth (N2D), a 3-channel plane head at every scale.

`apply(variables, batch, train=...)` reads ``batch.images_aug`` (networks see the jittered
frames), ``batch.superpixels (B, H, W) int32`` (4 / 6 channels) and ``batch.K`` (N2D: per
sample, scaled per decoder level) and returns `PlanesOutputs`. The parameter tree is
Monodepth2Net's (``depth/encoder``, ``depth/decoder``, ``pose/...``); only the shape of
``depth/encoder/conv1`` (input channels) and of the heads (3 outputs with N2D) differ.
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth import planes
from jaxdepth.geometry import invert_K
from jaxdepth.models.monodepth2_net import DepthNet, PoseNet, source_frame_poses
from jaxdepth.models.outputs import PlanesOutputs
from jaxdepth.models.pretrained import apply_imagenet_weights as apply_rgb

INPUT_CHANNELS = (3, 4, 6)


def _identity(y):
    return y


def encoder_input(image, superpixels, in_channels: int):
    """The depth encoder's input (seed 003 §3.2).

    image: (B, H, W, 3) in [0, 1]; superpixels: (B, H, W) int ids < H * W (unused for 3).
    3: RGB; 4: RGB + superpixel boundary map (see `jaxdepth.data.superpixels` for why not raw
    ids); 6: RGB + each pixel's superpixel mean colour. Returns (B, H, W, in_channels); a
    constant of the data (no gradient is taken through it).
    """
    if in_channels == 3:
        return image
    if superpixels is None:
        raise ValueError(f"a {in_channels}-channel input needs batch.superpixels (B, H, W)")
    if superpixels.shape != image.shape[:3]:
        raise ValueError(f"superpixels {superpixels.shape} do not match the image "
                         f"{image.shape[:3]}")
    if in_channels == 4:
        extra = planes.superpixel_boundaries(superpixels)
    elif in_channels == 6:
        extra = planes.segment_mean(image, superpixels, image.shape[1] * image.shape[2])
    else:
        raise ValueError(f"in_channels must be one of {INPUT_CHANNELS}, got {in_channels}")
    return jax.lax.stop_gradient(jnp.concatenate([image, extra], axis=-1))


class PlanesNet(nn.Module):
    """Depth (plane coefficients with n2d) of frame 0 and the poses of frame_ids[1:]."""

    frame_ids: Sequence[int] = (0, -1, 1)
    num_layers: int = 18
    pose_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    in_channels: int = 4
    n2d: bool = True
    min_depth: float = 0.1
    max_depth: float = 100.0

    def setup(self):
        head = dict(num_output_channels=3, activation=_identity) if self.n2d else {}
        self.depth = DepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                              in_channels=self.in_channels, **head)
        self.pose = PoseNet(num_layers=self.pose_num_layers)

    def __call__(self, batch, train: bool = False) -> PlanesOutputs:
        images_aug = batch.images_aug
        target = images_aug[:, 0]
        disps, coeffs = self.predict_depth(target, batch.K, batch.superpixels, train=train)
        axisangle, translation = source_frame_poses(self.pose, images_aug, self.frame_ids, train)
        return PlanesOutputs(disps, coeffs, axisangle, translation)

    def predict_depth(self, image, K, superpixels=None, train: bool = False):
        """image (B, H, W, 3), K (B, 3, 3) of that image, superpixels (B, H, W) ->
        (disps, coeffs): tuples over scales of sigmoid-range disparity (B, h, w, 1) (the
        input of `geometry.disp_to_depth`) and, with n2d, plane coefficients (B, h, w, 3)
        (empty tuple without)."""
        heads = self.depth(encoder_input(image, superpixels, self.in_channels), train=train)
        if not self.n2d:
            return tuple(heads), ()
        disps, coeffs = [], []
        for s, raw in zip(self.scales, heads):
            inv_K = invert_K(planes.scale_intrinsics(K.astype(raw.dtype), 0.5 ** s))
            c, sig = planes.bounded_planes(raw, inv_K, self.min_depth, self.max_depth)
            disps.append(sig)
            coeffs.append(c)
        return tuple(disps), tuple(coeffs)


def expand_first_conv(kernel, in_channels: int) -> np.ndarray:
    """ImageNet conv1 (7, 7, 3, 64) -> (7, 7, in_channels, 64): the RGB filters kept as
    trained, the extra input channels initialised to zero, so the pretrained network's
    response is unchanged at the start and the new channels learn from there (their weights
    get gradient = input x upstream gradient). The reference re-initialises the whole conv1
    at random instead, losing the pretrained RGB filters."""
    kernel = np.asarray(kernel)
    if kernel.ndim != 4 or kernel.shape[2] != 3:
        raise ValueError(f"expand_first_conv: expected a (7, 7, 3, C) kernel, got {kernel.shape}")
    if in_channels < 3:
        raise ValueError(f"expand_first_conv: in_channels={in_channels} < 3")
    extra = np.zeros(kernel.shape[:2] + (in_channels - 3, kernel.shape[3]), kernel.dtype)
    return np.concatenate([kernel, extra], axis=2)


def apply_imagenet_weights(state: dict, path: str, in_channels: int) -> dict:
    """`jaxdepth.models.pretrained.apply_imagenet_weights` for a depth encoder with
    `in_channels` inputs: the weights go in through the RGB slice of conv1, then conv1 is
    expanded with `expand_first_conv`. Same file formats and errors as that function."""
    if in_channels == 3:
        return apply_rgb(state, path)
    params = state["params"]
    kernel = params["depth"]["encoder"]["conv1"]["kernel"]

    def with_kernel(p, k):
        enc = p["depth"]["encoder"]
        enc = {**enc, "conv1": {**enc["conv1"], "kernel": k}}
        return {**p, "depth": {**p["depth"], "encoder": enc}}

    rgb = apply_rgb({**state, "params": with_kernel(params, kernel[:, :, :3])}, path)
    loaded = np.asarray(rgb["params"]["depth"]["encoder"]["conv1"]["kernel"])
    full = jax.device_put(expand_first_conv(loaded, in_channels).astype(kernel.dtype),
                          getattr(kernel, "sharding", None))
    return {**rgb, "params": with_kernel(rgb["params"], full)}
