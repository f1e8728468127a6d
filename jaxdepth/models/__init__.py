"""jaxdepth networks (Flax Linen, NHWC, float32) and weight import from PyTorch.

    ResnetEncoder   ResNet-18/34/50 trunk -> 5 feature maps (Monodepth2's encoder)
    DepthDecoder    Monodepth2's U-Net decoder with a pluggable output head
    PoseDecoder     features -> (axisangle, translation), scaled by 0.01

Weight conversion lives in `jaxdepth.models.convert`.
"""
from jaxdepth.models.depth_decoder import DepthDecoder
from jaxdepth.models.pose_decoder import PoseDecoder
from jaxdepth.models.resnet import ResnetEncoder

__all__ = ["DepthDecoder", "PoseDecoder", "ResnetEncoder"]
