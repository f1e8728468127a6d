"""ResNet encoders (torchvision layout) returning Monodepth2's five feature maps.

Parameter tree (maps 1:1 to torchvision's state-dict names, see `jaxdepth.models.convert`):

    conv1/kernel                         conv1.weight
    bn1/{scale,bias}, bn1/{mean,var}     bn1.{weight,bias,running_mean,running_var}
    layer{l}_{b}/conv{k}/kernel          layer{l}.{b}.conv{k}.weight
    layer{l}_{b}/bn{k}/...               layer{l}.{b}.bn{k}.*
    layer{l}_{b}/downsample_conv/kernel  layer{l}.{b}.downsample.0.weight
    layer{l}_{b}/downsample_bn/...       layer{l}.{b}.downsample.1.*

(`{scale,bias}` live in `params`, `{mean,var}` in `batch_stats`.) There is no classifier.
"""
from __future__ import annotations

from typing import ClassVar, Tuple

import jax
from flax import linen as nn

from jaxdepth.models.layers import BatchNorm, conv, max_pool, resnet_kernel_init

# Blocks per stage, and whether the stage uses bottleneck blocks (torchvision's table).
RESNET_LAYOUTS = {
    18: ((2, 2, 2, 2), False),
    34: ((3, 4, 6, 3), False),
    50: ((3, 4, 6, 3), True),
    101: ((3, 4, 23, 3), True),
    152: ((3, 8, 36, 3), True),
}
_STAGE_WIDTHS = (64, 128, 256, 512)

# Monodepth2's input normalisation: one mean / std for all channels (not ImageNet's).
_INPUT_MEAN = 0.45
_INPUT_STD = 0.225


def _bconv(x, features, kernel, strides, padding, name):
    return conv(x, features, kernel, strides=strides, padding=padding, use_bias=False,
                kernel_init=resnet_kernel_init, name=name)


class BasicBlock(nn.Module):
    """Two 3x3 convs + identity (ResNet-18/34). x: (B, H, W, Cin) -> (B, H/s, W/s, width)."""
    width: int
    strides: int = 1
    expansion: ClassVar[int] = 1

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        y = _bconv(x, self.width, 3, self.strides, 1, "conv1")
        y = nn.relu(BatchNorm(name="bn1")(y, train))
        y = _bconv(y, self.width, 3, 1, 1, "conv2")
        y = BatchNorm(name="bn2")(y, train)
        return nn.relu(y + _shortcut(x, self.width, self.strides, train))


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (stride here, torchvision v1.5) -> 1x1 x4 + identity (ResNet-50+).

    x: (B, H, W, Cin) -> (B, H/s, W/s, 4 * width).
    """
    width: int
    strides: int = 1
    expansion: ClassVar[int] = 4

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        y = _bconv(x, self.width, 1, 1, 0, "conv1")
        y = nn.relu(BatchNorm(name="bn1")(y, train))
        y = _bconv(y, self.width, 3, self.strides, 1, "conv2")
        y = nn.relu(BatchNorm(name="bn2")(y, train))
        y = _bconv(y, self.width * 4, 1, 1, 0, "conv3")
        y = BatchNorm(name="bn3")(y, train)
        return nn.relu(y + _shortcut(x, self.width * 4, self.strides, train))


def _shortcut(x, out_ch, strides, train):
    """Identity, or torchvision's 1x1 stride-s conv + BN (no padding) when the shape changes.

    Must be called from inside the owning block's compact `__call__` (it creates submodules).
    """
    if strides == 1 and x.shape[-1] == out_ch:
        return x
    y = _bconv(x, out_ch, 1, strides, 0, "downsample_conv")
    return BatchNorm(name="downsample_bn")(y, train)


class ResnetEncoder(nn.Module):
    """ImageNet-style ResNet trunk returning the 5 feature maps Monodepth2 decodes.

    num_layers: 18, 34, 50 (also 101, 152). num_input_images frames of in_channels each are
    stacked on the channel axis (2 for Monodepth2's pose encoder).

    __call__(x, *, train) with x: (B, H, W, in_channels * num_input_images) float32 in [0, 1]
    returns a tuple of 5 arrays with strides 2, 4, 8, 16, 32 and channels `num_ch_enc`:
    relu(bn1(conv1(x))), layer1(maxpool(.)), layer2, layer3, layer4. train=True normalises
    with batch statistics and must be applied with mutable=['batch_stats'].
    """
    num_layers: int = 18
    num_input_images: int = 1
    in_channels: int = 3

    @property
    def num_ch_enc(self) -> Tuple[int, ...]:
        """Channels of the 5 returned feature maps, e.g. (64, 64, 128, 256, 512)."""
        _, bottleneck = _layout(self.num_layers)
        mult = 4 if bottleneck else 1
        return (64,) + tuple(w * mult for w in _STAGE_WIDTHS)

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool) -> Tuple[jax.Array, ...]:
        blocks, bottleneck = _layout(self.num_layers)
        want = self.in_channels * self.num_input_images
        if x.ndim != 4 or x.shape[-1] != want:
            raise ValueError(
                f"ResnetEncoder: x must be (B, H, W, {want}) (in_channels={self.in_channels} "
                f"x num_input_images={self.num_input_images}), got shape {x.shape}")
        block_cls = Bottleneck if bottleneck else BasicBlock
        x = (x - _INPUT_MEAN) / _INPUT_STD
        x = _bconv(x, 64, 7, 2, 3, "conv1")
        x = nn.relu(BatchNorm(name="bn1")(x, train))
        features = [x]
        # -inf padding, as torch's MaxPool2d(3, 2, padding=1); its gradient tap by tap.
        x = max_pool(x, 3, 2, 1)
        for stage, (n_blocks, width) in enumerate(zip(blocks, _STAGE_WIDTHS)):
            for b in range(n_blocks):
                strides = 2 if (b == 0 and stage > 0) else 1
                x = block_cls(width, strides, name=f"layer{stage + 1}_{b}")(x, train)
            features.append(x)
        return tuple(features)


def _layout(num_layers: int):
    if num_layers not in RESNET_LAYOUTS:
        raise ValueError(f"ResnetEncoder: num_layers must be one of {sorted(RESNET_LAYOUTS)}, "
                         f"got {num_layers}")
    return RESNET_LAYOUTS[num_layers]
