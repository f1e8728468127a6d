"""ManyDepth (Watson et al., CVPR 2021): a multi-frame depth network whose
encoder fuses an adaptive cost volume at 1/4 resolution, trained with a single-frame
Monodepth2 teacher and a shared pose network.

Variables of `ManyDepthNet`:

    params/depth/...          the single-frame teacher (Monodepth2's `DepthNet`)
    params/pose/...           the pose network (6-channel ResNet + decoder)
    params/multi_encoder/...  `MatchingEncoder`: ResNet names (conv1, bn1, layer{l}_{b}) plus
                              reduce_conv, so ImageNet weights graft onto it unchanged
    params/multi_decoder/...  Monodepth2's decoder on the fused features
    batch_stats/{depth, pose, multi_encoder}/...   BatchNorm running statistics
    batch_stats/min_depth_bin, max_depth_bin   the adaptive depth range (float32 scalars)
    batch_stats/num_updates                    train-mode calls so far (int32 scalar)

The adaptive range and the counter live in ``batch_stats`` so that they are part of the train
state: updated by every train-mode call (with ``mutable=['batch_stats']``), checkpointed and
restored with it, replicated like the BatchNorm statistics.
"""
from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxdepth import cost_volume as cv
from jaxdepth import geometry
from jaxdepth.models.depth_decoder import DepthDecoder
from jaxdepth.models.layers import (AUGMENT_RNG, BatchNorm, max_pool, resnet_kernel_init,
                                    torch_default_bias_init, torch_default_kernel_init)
from jaxdepth.models.monodepth2_net import DepthNet, PoseNet, encoder_channels
from jaxdepth.models.outputs import ManyDepthOutputs
from jaxdepth.models.resnet import RESNET_LAYOUTS, BasicBlock, Bottleneck

# ResnetEncoder's input normalisation (Monodepth2: one mean / std for all channels).
_INPUT_MEAN, _INPUT_STD = 0.45, 0.225
_STAGE_WIDTHS = (64, 128, 256, 512)
# Lookup modes of the training augmentations (per sample).
LOOKUP_REAL, LOOKUP_STATIC, LOOKUP_MISSING = 0, 1, 2
NEVER = 2 ** 31 - 1


class MatchingEncoder(nn.Module):
    """ResNet encoder with ManyDepth's cost volume after layer1.

    __call__(target, lookup, K, T, min_depth, max_depth, *, train):
      target, lookup: (B, H, W, 3) in [0, 1]; K: (B, 3, 3) image intrinsics; T: (B, 4, 4)
      target -> lookup camera; min_depth, max_depth: scalars (the adaptive range).
    Returns (features, volume, depths): the 5 maps Monodepth2's decoder takes (the 1/4 skip
    is layer1's output before fusion, as the reference), the `CostVolume` and the (B, D)
    hypotheses. As in the reference, the cost volume is a constant (built from
    stop_gradient features: the encoder learns through reduce_conv's feature input and the
    skips, never through the matching), and reduce_conv sees it zeroed at the pixels that
    are not fully observed (`CostVolume.observed`); the argmin depth is taken before that.
    The lookup frame runs through conv1 .. layer1 in its own call, before the
    target, so each is normalised by its own batch statistics in train mode and no gradient
    reaches the encoder through it; BatchNorm running statistics of those layers are updated
    twice per step (lookup, then target), as the pose encoder's are.
    """
    num_layers: int = 18
    num_depth_bins: int = cv.DEFAULT_NUM_BINS
    border: int = cv.DEFAULT_BORDER
    hypotheses_per_step: int = 1

    def setup(self):
        blocks, bottleneck = RESNET_LAYOUTS[self.num_layers]
        block = Bottleneck if bottleneck else BasicBlock
        self.conv1 = nn.Conv(64, (7, 7), strides=(2, 2), padding=((3, 3), (3, 3)),
                             use_bias=False, kernel_init=resnet_kernel_init)
        self.bn1 = BatchNorm()
        for stage, (n, width) in enumerate(zip(blocks, _STAGE_WIDTHS)):
            layer = [block(width, 2 if (b == 0 and stage > 0) else 1) for b in range(n)]
            setattr(self, f"layer{stage + 1}", layer)  # Flax names them layer{l}_{b}
        ch = encoder_channels(self.num_layers)[1]
        fan_in = 9 * (ch + self.num_depth_bins)
        self.reduce_conv = nn.Conv(ch, (3, 3), padding=((1, 1), (1, 1)),
                                   kernel_init=torch_default_kernel_init,
                                   bias_init=torch_default_bias_init(fan_in))

    def _stem(self, x, train):
        x = (x - _INPUT_MEAN) / _INPUT_STD
        x0 = nn.relu(self.bn1(self.conv1(x), train))
        x = max_pool(x0, 3, 2, 1)
        for blk in self.layer1:
            x = blk(x, train)
        return x0, x

    def __call__(self, target, lookup, K, T, min_depth, max_depth, *, train: bool):
        b = target.shape[0]
        _, lookup_feats = self._stem(lookup, train)
        x0, feats = self._stem(target, train)
        lo = jnp.broadcast_to(jnp.asarray(min_depth, jnp.float32), (b,))
        hi = jnp.broadcast_to(jnp.asarray(max_depth, jnp.float32), (b,))
        depths = cv.depth_hypotheses(lo, hi, self.num_depth_bins)
        volume = cv.build_cost_volume(jax.lax.stop_gradient(feats), lookup_feats,
                                      cv.scale_intrinsics(K), T, depths, self.border,
                                      self.hypotheses_per_step)
        cost = volume.cost * volume.observed.astype(volume.cost.dtype)
        x = nn.relu(self.reduce_conv(jnp.concatenate([feats, cost], axis=-1)))
        out = [x0, feats]
        for layer in (self.layer2, self.layer3, self.layer4):
            for blk in layer:
                x = blk(x, train)
            out.append(x)
        return tuple(out), volume, depths


class ManyDepthNet(nn.Module):
    """Teacher, pose network and multi-frame network; frame_ids[0] = 0 is the target and frame
    -1 the cost volume's lookup frame.

    `apply(variables, batch, train=...)` reads ``batch.images_aug (B, F, H, W, 3)`` and
    ``batch.K`` and returns `ManyDepthOutputs`. In train mode (``mutable=['batch_stats']``)
    it also draws the lookup augmentation per sample (static camera with probability
    static_camera_prob, else missing frame with missing_frame_prob) from the train step's
    key (`_augment_key`), and, while num_updates < freeze_step, moves the depth
    range towards the teacher's (`update_depth_range`). The cost volume always uses the range
    from before the update. The pose given to the cost volume is a constant (stop_gradient):
    the pose network learns from the photometric losses only.
    """
    frame_ids: Sequence[int] = (0, -1, 1)
    num_layers: int = 18
    pose_num_layers: int = 18
    scales: Sequence[int] = (0, 1, 2, 3)
    min_depth: float = 0.1
    max_depth: float = 100.0
    num_depth_bins: int = cv.DEFAULT_NUM_BINS
    matching_border: int = cv.DEFAULT_BORDER
    hypotheses_per_step: int = 1
    depth_bin_momentum: float = 0.99
    depth_range_percentile: float = 0.0
    min_depth_bin_init: float = 0.1
    max_depth_bin_init: float = 10.0
    static_camera_prob: float = 0.25
    missing_frame_prob: float = 0.25
    freeze_step: int = NEVER
    frozen_eval: bool = False  # teacher and pose BatchNorm in eval mode (the frozen phase)
    seed: int = 0  # the lookup draws of a forward pass given no AUGMENT_RNG key
    activation: Callable = nn.sigmoid  # both networks' disparity heads

    def setup(self):
        self.depth = DepthNet(num_layers=self.num_layers, scales=tuple(self.scales),
                              activation=self.activation)
        self.pose = PoseNet(num_layers=self.pose_num_layers)
        self.multi_encoder = MatchingEncoder(num_layers=self.num_layers,
                                             num_depth_bins=self.num_depth_bins,
                                             border=self.matching_border,
                                             hypotheses_per_step=self.hypotheses_per_step)
        self.multi_decoder = DepthDecoder(num_ch_enc=encoder_channels(self.num_layers),
                                          scales=tuple(self.scales),
                                          activation=self.activation)
        self.min_bin = self.variable("batch_stats", "min_depth_bin",
                                     lambda: jnp.asarray(self.min_depth_bin_init, jnp.float32))
        self.max_bin = self.variable("batch_stats", "max_depth_bin",
                                     lambda: jnp.asarray(self.max_depth_bin_init, jnp.float32))
        self.num_updates = self.variable("batch_stats", "num_updates",
                                         lambda: jnp.zeros((), jnp.int32))

    def _lookup_index(self):
        if -1 not in self.frame_ids[1:]:
            raise ValueError(f"ManyDepthNet: frame_ids {tuple(self.frame_ids)} must include -1 "
                             "(the cost volume's lookup frame)")
        return list(self.frame_ids).index(-1)

    def _pose(self, target, source, fid, train):
        pair = (source, target) if fid < 0 else (target, source)
        a, t = self.pose(jnp.concatenate(pair, axis=-1), train=train)
        return a, t, geometry.pose_to_matrix(a, t, invert=fid < 0)

    def _augment_key(self):
        """The key of the lookup augmentation: the train step's (the AUGMENT_RNG stream,
        already folded with the step), or, for a train-mode forward pass given none (a
        direct `apply`), fold_in(key(seed), num_updates)."""
        if self.has_rng(AUGMENT_RNG):
            return self.make_rng(AUGMENT_RNG)
        return jax.random.fold_in(jax.random.key(self.seed), self.num_updates.value)

    def _lookup_modes(self, batch_size):
        u = jax.random.uniform(self._augment_key(), (batch_size,))
        static = u < self.static_camera_prob
        missing = (~static) & (u < self.static_camera_prob + self.missing_frame_prob)
        return jnp.where(static, LOOKUP_STATIC, jnp.where(missing, LOOKUP_MISSING, LOOKUP_REAL))

    def __call__(self, batch, train: bool = False):
        images = batch.images_aug
        target = images[:, 0]
        b = target.shape[0]
        frozen_train = train and not self.frozen_eval
        teacher = self.depth(target, train=frozen_train)
        axisangles, translations, mats = [], [], {}
        for j, fid in enumerate(self.frame_ids[1:], start=1):
            a, t, m = self._pose(target, images[:, j], fid, frozen_train)
            axisangles.append(a)
            translations.append(t)
            mats[j] = m
        j = self._lookup_index()
        lookup, T = images[:, j], jax.lax.stop_gradient(mats[j])
        if train and not self.is_initializing():
            mode = self._lookup_modes(b)
        else:
            mode = jnp.full((b,), LOOKUP_REAL, jnp.int32)
        lookup = jnp.where((mode == LOOKUP_STATIC)[:, None, None, None], target, lookup)
        T = jnp.where((mode == LOOKUP_MISSING)[:, None, None], 0.0, T)
        bins = jnp.stack([self.min_bin.value, self.max_bin.value])
        disps, volume, depths = self._multi(target, lookup, batch.K, T, bins, train)
        if train and not self.is_initializing():
            self._update_bins(teacher[0])
        return ManyDepthOutputs(
            tuple(disps), tuple(teacher), jnp.stack(axisangles, 1), jnp.stack(translations, 1),
            cv.argmin_depth(volume.cost, depths), volume.observed.astype(jnp.float32),
            mode.astype(jnp.int32), bins)

    def _multi(self, target, lookup, K, T, bins, train):
        feats, volume, depths = self.multi_encoder(target, lookup, K, T, bins[0], bins[1],
                                                   train=train)
        return self.multi_decoder(feats), volume, depths

    def _update_bins(self, teacher_sig):
        _, depth = geometry.disp_to_depth(jax.lax.stop_gradient(teacher_sig), self.min_depth,
                                          self.max_depth)
        lo, hi = update_depth_range(self.min_bin.value, self.max_bin.value, depth,
                                    self.depth_bin_momentum, self.min_depth,
                                    self.depth_range_percentile)
        active = self.num_updates.value < self.freeze_step
        self.min_bin.value = jnp.where(active, lo, self.min_bin.value)
        self.max_bin.value = jnp.where(active, hi, self.max_bin.value)
        self.num_updates.value = self.num_updates.value + 1

    def predict_depth(self, image, train: bool = False):
        """Single frame (B, H, W, 3) -> the teacher's sigmoid disparities (no lookup needed)."""
        return self.depth(image, train=train)

    def predict_multi(self, target, lookup, K, train: bool = False):
        """Target and previous frame (B, H, W, 3), K (B, 3, 3) -> (multi-frame sigmoid
        disparities over scales, argmin depth (B, H/4, W/4, 1), observed (B, H/4, W/4, 1))."""
        _, _, T = self._pose(target, lookup, -1, train)
        bins = jnp.stack([self.min_bin.value, self.max_bin.value])
        disps, volume, depths = self._multi(target, lookup, K, T, bins, train)
        return (tuple(disps), cv.argmin_depth(volume.cost, depths),
                volume.observed.astype(jnp.float32))


def update_depth_range(min_bin, max_bin, teacher_depth, momentum=0.99, min_depth=0.1,
                       percentile=0.0):
    """ManyDepth's adaptive range: an exponential moving average towards the batch mean of
    the per-image teacher depth range, widened by 10 % each way.

    min_bin, max_bin: scalars; teacher_depth: (B, H, W, 1). new_min = mean_b max(0.9 min_b,
    min_depth), new_max = mean_b 1.1 max_b; returns (momentum old + (1 - momentum) new) for
    both. percentile p > 0 (--depth_range_percentile, a departure from the reference):
    min_b and max_b are the image's p-th and (100 - p)-th depth percentiles instead of its
    extremes, so that a few teacher pixels at --min_depth (or far outliers) do not set the
    range that all 96 hypotheses share.
    """
    if percentile > 0:
        flat = teacher_depth.reshape(teacher_depth.shape[0], -1)
        per_min = jnp.percentile(flat, percentile, axis=1)
        per_max = jnp.percentile(flat, 100.0 - percentile, axis=1)
    else:
        per_min = jnp.min(teacher_depth, axis=(1, 2, 3))
        per_max = jnp.max(teacher_depth, axis=(1, 2, 3))
    new_min = jnp.mean(jnp.maximum(0.9 * per_min, min_depth))
    new_max = jnp.mean(1.1 * per_max)
    return (momentum * min_bin + (1.0 - momentum) * new_min,
            momentum * max_bin + (1.0 - momentum) * new_max)
