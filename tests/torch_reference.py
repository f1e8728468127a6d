"""PyTorch reference outputs for tests/test_convert.py (run with the torch interpreter).

    .venv-torch/bin/python tests/torch_reference.py OUT.npz [--arch 18|50]

Builds, in plain torch (torchvision is not required), randomly initialised networks with the
state-dict names of torchvision's ResNet and of Monodepth2's depth.pth / pose.pth, runs them
on random NCHW inputs in eval and in train mode, and writes one .npz holding, per case:

    <case>/sd/<torch key>        state dict before any forward pass (numpy)
    <case>/in/<k>                inputs, NCHW as torch sees them
    <case>/eval/<k>, train/<k>   outputs (NCHW) in eval mode / train mode
    <case>/after/<torch key>     BN running statistics after the train-mode pass

Cases: 'enc3' (3-channel ResNet, torchvision keys), 'enc6' (6-channel pose encoder, Monodepth2
'encoder.' keys plus its height / width / use_stereo entries), 'depth' (depth decoder), 'pose'
(pose decoder, 1 input, 2 frames) and 'pose2' (2 inputs, 1 frame). With --arch 50 only a
3-channel ResNet-50, 'enc3'. This file imports no jaxdepth code.
"""
import argparse
import copy
from collections import OrderedDict

import numpy as np
import torch
from torch import nn


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin, width, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.downsample = _downsample(cin, width, stride)

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin, width, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, 4 * width, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(4 * width)
        self.downsample = _downsample(cin, 4 * width, stride)

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = torch.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


def _downsample(cin, cout, stride):
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))


class ResNet(nn.Module):
    """torchvision's ResNet layout; forward returns Monodepth2's 5 features of (x-0.45)/0.225."""

    def __init__(self, block, layers, in_ch=3):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = 64
        for i, (n, width) in enumerate(zip(layers, (64, 128, 256, 512))):
            blocks = []
            for b in range(n):
                blocks.append(block(cin, width, 2 if (b == 0 and i > 0) else 1))
                cin = width * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(cin, 1000)

    def forward(self, x):
        x = (x - 0.45) / 0.225
        f = [self.relu(self.bn1(self.conv1(x)))]
        x = self.maxpool(f[0])
        for name in ("layer1", "layer2", "layer3", "layer4"):
            x = getattr(self, name)(x)
            f.append(x)
        return f


class Conv3x3(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Decoder as described: convs in an OrderedDict, stored in a ModuleList 'decoder'."""

    def __init__(self, enc=(64, 64, 128, 256, 512), scales=(0, 1, 2, 3)):
        super().__init__()
        dec = (16, 32, 64, 128, 256)
        self.scales = scales
        self.convs = OrderedDict()
        for i in range(4, -1, -1):
            self.convs[("upconv", i, 0)] = ConvBlock(enc[-1] if i == 4 else dec[i + 1], dec[i])
            self.convs[("upconv", i, 1)] = ConvBlock(dec[i] + (enc[i - 1] if i > 0 else 0),
                                                     dec[i])
        for s in scales:
            self.convs[("dispconv", s)] = Conv3x3(dec[s], 1)
        self.decoder = nn.ModuleList(list(self.convs.values()))

    def forward(self, feats):
        out, x = {}, feats[-1]
        for i in range(4, -1, -1):
            x = self.convs[("upconv", i, 0)](x)
            x = nn.functional.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], 1)
            x = self.convs[("upconv", i, 1)](x)
            if i in self.scales:
                out[i] = torch.sigmoid(self.convs[("dispconv", i)](x))
        return [out[s] for s in self.scales]


class PoseDecoder(nn.Module):
    def __init__(self, cin=512, num_input_features=1, num_frames=2):
        super().__init__()
        self.n = num_frames
        self.convs = OrderedDict()
        self.convs["squeeze"] = nn.Conv2d(cin, 256, 1)
        self.convs[("pose", 0)] = nn.Conv2d(num_input_features * 256, 256, 3, 1, 1)
        self.convs[("pose", 1)] = nn.Conv2d(256, 256, 3, 1, 1)
        self.convs[("pose", 2)] = nn.Conv2d(256, 6 * num_frames, 1)
        self.net = nn.ModuleList(list(self.convs.values()))

    def forward(self, input_features):
        x = torch.cat([torch.relu(self.convs["squeeze"](f[-1])) for f in input_features], 1)
        for i in range(3):
            x = self.convs[("pose", i)](x)
            if i != 2:
                x = torch.relu(x)
        x = 0.01 * x.mean(3).mean(2).view(-1, self.n, 6)
        return [x[..., :3], x[..., 3:]]


def _randomise_bn(model, gen):
    """Non-trivial affine parameters and running statistics, so eval mode is tested."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            c = m.num_features
            m.weight.data = torch.rand(c, generator=gen) + 0.5
            m.bias.data = 0.1 * torch.randn(c, generator=gen)
            m.running_mean.data = 0.1 * torch.randn(c, generator=gen)
            m.running_var.data = torch.rand(c, generator=gen) + 0.5


def _np(t):
    return t.detach().cpu().numpy().astype(np.float32)


def _run_case(out, case, model, inputs, prefix="", extra=None):
    """Eval and train forward passes of `model` on `inputs` (a list of tensors)."""
    sd = {prefix + k: _np(v) if v.is_floating_point() else v.numpy()
          for k, v in model.state_dict().items()}
    sd.update(extra or {})
    for k, v in sd.items():
        out[f"{case}/sd/{k}"] = v
    for k, x in enumerate(inputs):
        out[f"{case}/in/{k}"] = _np(x)
    model.eval()
    with torch.no_grad():
        for k, y in enumerate(model(*inputs)):
            out[f"{case}/eval/{k}"] = _np(y)
    trained = copy.deepcopy(model).train()
    with torch.no_grad():
        for k, y in enumerate(trained(*inputs)):
            out[f"{case}/train/{k}"] = _np(y)
    for k, v in trained.state_dict().items():
        if "running" in k:
            out[f"{case}/after/{prefix + k}"] = _np(v)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--arch", type=int, default=18, choices=(18, 50))
    args = parser.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(1)
    b, h, w = 2, 64, 96
    out = {}
    if args.arch == 50:
        enc = ResNet(Bottleneck, (3, 4, 6, 3))
        _randomise_bn(enc, gen)
        _run_case(out, "enc3", enc, [torch.rand(b, 3, h, w, generator=gen)])
        np.savez(args.out, **out)
        return
    enc3 = ResNet(BasicBlock, (2, 2, 2, 2))
    _randomise_bn(enc3, gen)
    _run_case(out, "enc3", enc3, [torch.rand(b, 3, h, w, generator=gen)])
    enc6 = ResNet(BasicBlock, (2, 2, 2, 2), in_ch=6)
    _randomise_bn(enc6, gen)
    meta = {"height": np.asarray(h), "width": np.asarray(w), "use_stereo": np.asarray(False)}
    _run_case(out, "enc6", enc6, [torch.rand(b, 6, h, w, generator=gen)], "encoder.", meta)

    enc = (64, 64, 128, 256, 512)
    feats = [torch.randn(b, c, h // 2 ** (k + 1), w // 2 ** (k + 1), generator=gen)
             for k, c in enumerate(enc)]
    dec = DepthDecoder(enc)
    _run_case(out, "depth", _ListIn(dec), feats)

    pose = PoseDecoder(512, 1, 2)
    last = torch.rand(b, 512, h // 32, w // 32, generator=gen)
    _run_case(out, "pose", _ListIn(pose, groups=1), [last])
    pose2 = PoseDecoder(512, 2, 1)
    pair = [torch.rand(b, 512, h // 32, w // 32, generator=gen) for _ in range(2)]
    _run_case(out, "pose2", _ListIn(pose2, groups=2), pair)
    np.savez(args.out, **out)


class _ListIn(nn.Module):
    """Adapts list-taking decoders to positional inputs; keeps the inner state-dict names."""

    def __init__(self, inner, groups=None):
        super().__init__()
        self.inner, self.groups = inner, groups

    def forward(self, *xs):
        if self.groups is None:
            return self.inner(list(xs))
        return self.inner([[x] for x in xs])

    def state_dict(self, *a, **k):
        return self.inner.state_dict(*a, **k)


if __name__ == "__main__":
    main()
