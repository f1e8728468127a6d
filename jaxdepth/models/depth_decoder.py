"""Monodepth2's U-Net depth decoder with a pluggable output head.

The head is `reflect_conv3x3(num_output_channels) -> activation` at every decoder level in
`scales`. The default (1 channel, sigmoid) is Monodepth2's disparity head; other methods reuse
the same decoder by changing only the head, e.g.

    DepthDecoder(num_output_channels=2, activation=vdn_head)        # VDN: (mu, sigma) with a
                                                                     # linear, clipped scale
    DepthDecoder(num_output_channels=3, activation=lambda y: y)     # plane parameters
    DepthDecoder(num_output_channels=n_bins, activation=jax.nn.softmax)  # N-bin volume

where `activation` is any callable (B, h, w, C) -> (B, h, w, C') applied to the raw conv output.

Parameter tree (torch names in Monodepth2's `depth.pth`, see `jaxdepth.models.convert`):

    upconv_{i}_{j}/{kernel,bias}   decoder.{2 * (4 - i) + j}.conv.conv.{weight,bias}
    head_{s}/{kernel,bias}         decoder.{10 + k}.conv.{weight,bias}   (s = scales[k])
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
from flax import linen as nn

from jaxdepth.models.layers import reflect_conv3x3, upsample_nearest2x


class DepthDecoder(nn.Module):
    """Monodepth2 decoder: for i = 4..0, ConvBlock -> nearest x2 -> concat skip i-1 -> ConvBlock.

    ConvBlock = reflection-padded 3x3 conv + ELU. Never a transposed convolution (slow on
    XLA CPU).

    __call__(features) takes the encoder's 5 maps, features[k]: (B, H / 2^(k+1), W / 2^(k+1),
    num_ch_enc[k]), and returns a tuple aligned with `scales`: output s is
    (B, H / 2^s, W / 2^s, num_output_channels) after `activation`. H and W must be multiples
    of 32 so that every upsampled map meets its skip connection.
    """
    num_ch_enc: Sequence[int] = (64, 64, 128, 256, 512)
    scales: Sequence[int] = (0, 1, 2, 3)
    num_output_channels: int = 1
    activation: Callable[[jax.Array], jax.Array] = nn.sigmoid
    num_ch_dec: Sequence[int] = (16, 32, 64, 128, 256)
    # Initial bias of the heads (None: torch's): one value for every channel, or one per
    # channel (a tuple of num_output_channels values, e.g. the discrete volume's logits).
    head_bias: Optional[Union[float, Tuple[float, ...]]] = None

    @nn.compact
    def __call__(self, features: Sequence[jax.Array]) -> Tuple[jax.Array, ...]:
        _check_features(features, tuple(self.num_ch_enc), tuple(self.scales))
        outputs = {}
        head_init = None
        if self.head_bias is not None:
            bias = jnp.asarray(self.head_bias, jnp.float32)
            if bias.ndim and bias.shape != (self.num_output_channels,):
                raise ValueError(f"DepthDecoder: head_bias has {bias.shape[0]} values, the "
                                 f"heads {self.num_output_channels} channels")
            head_init = nn.initializers.constant(bias)
        x = features[4]
        for i in range(4, -1, -1):
            x = nn.elu(reflect_conv3x3(x, self.num_ch_dec[i], name=f"upconv_{i}_0"))
            x = upsample_nearest2x(x)
            if i > 0:
                x = jnp.concatenate([x, features[i - 1]], axis=-1)
            x = nn.elu(reflect_conv3x3(x, self.num_ch_dec[i], name=f"upconv_{i}_1"))
            if i in self.scales:
                y = reflect_conv3x3(x, self.num_output_channels, name=f"head_{i}",
                                    bias_init=head_init)
                outputs[i] = self.activation(y)
        return tuple(outputs[s] for s in self.scales)


def _check_features(features, num_ch_enc, scales):
    """Clear errors for the mistakes that otherwise surface as an opaque concat shape error."""
    if len(features) != 5 or len(num_ch_enc) != 5:
        raise ValueError(f"DepthDecoder: expects 5 encoder features and 5 num_ch_enc, got "
                         f"{len(features)} features and num_ch_enc={num_ch_enc}")
    if not scales or any(s not in range(5) for s in scales) or len(set(scales)) != len(scales):
        raise ValueError(f"DepthDecoder: scales must be distinct levels in 0..4, got {scales}")
    for k, (f, c) in enumerate(zip(features, num_ch_enc)):
        if f.ndim != 4 or f.shape[-1] != c:
            raise ValueError(f"DepthDecoder: features[{k}] must be (B, h, w, {c}) "
                             f"(num_ch_enc[{k}]), got shape {f.shape}")
    h, w = features[4].shape[1:3]
    for k in range(4):
        want = (h * 2 ** (4 - k), w * 2 ** (4 - k))
        if tuple(features[k].shape[1:3]) != want:
            raise ValueError(
                f"DepthDecoder: features[{k}] is {tuple(features[k].shape[1:3])}, expected "
                f"{want} from features[4]; the input height and width must be multiples of 32")
