"""BiSeNet V1 (Yu et al., ECCV 2018, the version the paper cites): a Spatial Path of three
stride-2 convolutions keeps detail at 1/8 resolution; a Context Path (a ResNet-18-layout
backbone) gives receptive field at 1/16 and 1/32, refined by Attention Refinement Modules
and a global-average-pooled context; a Feature Fusion Module joins both paths.

What differs from the original, and why: the Context Path is a slim ResNet-18 layout
(torchvision's `BasicBlock`, widths base*(1,2,4,8) with base 16 instead of 64, randomly
initialised; the original used an ImageNet-pretrained ResNet-18/Xception) so that it trains
on a CPU from scratch; the two auxiliary training heads are left out so that the
LightningModule needs no architecture-specific loss.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.models.resnet import BasicBlock

from training.models.registry import register


def conv_bn_relu(cin: int, cout: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def res_layer(cin: int, cout: int, stride: int, blocks: int = 2) -> nn.Sequential:
    """One ResNet-18 stage of BasicBlocks (torchvision's), downsampling by `stride`."""
    down = None
    if stride != 1 or cin != cout:
        down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
    layers = [BasicBlock(cin, cout, stride, down)]
    layers += [BasicBlock(cout, cout) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class AttentionRefinement(nn.Module):
    """ARM: channel attention from the globally pooled feature."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = conv_bn_relu(cin, cout)
        self.att = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cout, cout, 1, bias=False),
                                 nn.BatchNorm2d(cout), nn.Sigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        return x * self.att(x)


class FeatureFusion(nn.Module):
    """FFM: concatenate the two paths, then re-weight channels (squeeze-excitation style)."""

    def __init__(self, cin: int, cout: int, reduction: int = 4):
        super().__init__()
        self.conv = conv_bn_relu(cin, cout, 1)
        self.att = nn.Sequential(nn.AdaptiveAvgPool2d(1),
                                 nn.Conv2d(cout, cout // reduction, 1), nn.ReLU(inplace=True),
                                 nn.Conv2d(cout // reduction, cout, 1), nn.Sigmoid())

    def forward(self, sp: torch.Tensor, cp: torch.Tensor) -> torch.Tensor:
        x = self.conv(torch.cat([sp, cp], 1))
        return x + x * self.att(x)


class BiSeNetV1(nn.Module):
    def __init__(self, num_classes: int, in_channels: int = 3, base: int = 16, mid: int = 64):
        super().__init__()
        # Spatial Path: three stride-2 conv-bn-relu, output 1/8 resolution.
        self.spatial = nn.Sequential(conv_bn_relu(in_channels, base * 2, 7, 2),
                                     conv_bn_relu(base * 2, base * 2, 3, 2),
                                     conv_bn_relu(base * 2, mid, 3, 2))
        # Context Path: ResNet-18 layout (stem /4, stages /4 /8 /16 /32).
        w = [base, base * 2, base * 4, base * 8]
        self.stem = nn.Sequential(conv_bn_relu(in_channels, w[0], 7, 2), nn.MaxPool2d(3, 2, 1))
        self.layer1 = res_layer(w[0], w[0], 1)
        self.layer2 = res_layer(w[0], w[1], 2)
        self.layer3 = res_layer(w[1], w[2], 2)
        self.layer4 = res_layer(w[2], w[3], 2)
        self.arm16 = AttentionRefinement(w[2], mid)
        self.arm32 = AttentionRefinement(w[3], mid)
        self.global_ctx = nn.Sequential(nn.AdaptiveAvgPool2d(1), conv_bn_relu(w[3], mid, 1))
        self.refine16 = conv_bn_relu(mid, mid)
        self.refine32 = conv_bn_relu(mid, mid)
        self.ffm = FeatureFusion(2 * mid, 2 * mid)
        self.head = nn.Sequential(conv_bn_relu(2 * mid, mid), nn.Conv2d(mid, num_classes, 1))
        self.stride = 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        sp = self.spatial(x)
        c = self.layer2(self.layer1(self.stem(x)))
        c16 = self.layer3(c)
        c32 = self.layer4(c16)
        x32 = self.arm32(c32) + self.global_ctx(c32)
        x32 = self.refine32(F.interpolate(x32, size=c16.shape[-2:], mode="nearest"))
        x16 = self.arm16(c16) + x32
        x16 = self.refine16(F.interpolate(x16, size=sp.shape[-2:], mode="nearest"))
        out = self.head(self.ffm(sp, x16))
        return F.interpolate(out, size=size, mode="bilinear", align_corners=False)


@register("bisenet")
def bisenet(num_classes: int, **kw) -> BiSeNetV1:
    return BiSeNetV1(num_classes, **kw)
