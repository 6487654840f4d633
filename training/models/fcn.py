"""FCN-8s (Long et al. 2015): a VGG-style classifier made fully convolutional, with score
maps from pool3, pool4 and the last layer fused by upsampling ("skip architecture").

Small for CPU training: five VGG stages of widths base*(1,2,4,8,8) with base 16 (VGG-16's
64), two convolutions per stage, batch norm, and the fc6/fc7 layers as a 3x3 and a 1x1
convolution of width 8*base*2 (the original's 7x7/4096 would dominate the cost).
Upsampling is bilinear, as in FCN's initialisation of its deconvolutions, kept fixed.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from training.models.registry import register


def vgg_stage(cin: int, cout: int, n: int = 2) -> nn.Sequential:
    """n 3x3 conv + BN + ReLU, then 2x2 max pooling (one VGG block)."""
    layers: list[nn.Module] = []
    for i in range(n):
        layers += [nn.Conv2d(cin if i == 0 else cout, cout, 3, padding=1, bias=False),
                   nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    layers.append(nn.MaxPool2d(2))
    return nn.Sequential(*layers)


class FCN8s(nn.Module):
    def __init__(self, num_classes: int, in_channels: int = 3, base: int = 16, dropout: float = 0.1):
        super().__init__()
        w = [base, base * 2, base * 4, base * 8, base * 8]
        self.stages = nn.ModuleList([vgg_stage(in_channels, w[0]), vgg_stage(w[0], w[1]),
                                     vgg_stage(w[1], w[2], 3), vgg_stage(w[2], w[3], 3),
                                     vgg_stage(w[3], w[4], 3)])
        fc = w[4] * 2
        self.fc = nn.Sequential(
            nn.Conv2d(w[4], fc, 3, padding=1, bias=False), nn.BatchNorm2d(fc), nn.ReLU(inplace=True),
            nn.Dropout2d(dropout),
            nn.Conv2d(fc, fc, 1, bias=False), nn.BatchNorm2d(fc), nn.ReLU(inplace=True),
            nn.Dropout2d(dropout))
        self.score_fr = nn.Conv2d(fc, num_classes, 1)
        self.score_pool4 = nn.Conv2d(w[3], num_classes, 1)
        self.score_pool3 = nn.Conv2d(w[2], num_classes, 1)
        self.stride = 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        pool3, pool4 = feats[2], feats[3]
        s = self.score_fr(self.fc(x))
        s = F.interpolate(s, size=pool4.shape[-2:], mode="bilinear", align_corners=False)
        s = s + self.score_pool4(pool4)
        s = F.interpolate(s, size=pool3.shape[-2:], mode="bilinear", align_corners=False)
        s = s + self.score_pool3(pool3)
        return F.interpolate(s, size=size, mode="bilinear", align_corners=False)


@register("fcn")
def fcn(num_classes: int, **kw) -> FCN8s:
    return FCN8s(num_classes, **kw)
