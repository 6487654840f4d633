"""UNet (Ronneberger et al. 2015): a contracting path, an expanding path and skip connections.

Small for CPU training: base width 16 (the paper's 64), four poolings, batch norm after each
convolution (a now-standard addition), bilinear upsampling followed by a convolution instead
of transposed convolutions (avoids checkerboard artefacts on thin canes), padded convolutions
so the output has the input's size.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from training.models.registry import register


def double_conv(cin: int, cout: int) -> nn.Sequential:
    """Two 3x3 conv + BN + ReLU, the unit of both paths."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    def __init__(self, num_classes: int, in_channels: int = 3, base: int = 16, depth: int = 4,
                 top_width: int | None = None):
        """`top_width`: channels of the last expanding block, the features the 1x1 head
        classifies (default `base`). At base 8 the six classes share eight channels, two or
        three of them dead after training, and the rarest classes (leaf, sign) got none."""
        super().__init__()
        widths = [base * 2 ** i for i in range(depth + 1)]
        top = int(base if top_width is None else top_width)
        if top < 1:
            raise ValueError(f"top_width must be a positive channel count, got {top_width}")
        self.down = nn.ModuleList([double_conv(in_channels, widths[0])])
        self.down.extend(double_conv(widths[i], widths[i + 1]) for i in range(depth))
        self.up = nn.ModuleList(double_conv(widths[i + 1] + widths[i], top if i == 0 else widths[i])
                                for i in reversed(range(depth)))
        self.head = nn.Conv2d(top, num_classes, 1)
        self.stride = 2 ** depth

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        skips.pop()
        for block in self.up:
            skip = skips.pop()
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], 1))
        return self.head(x)


@register("unet")
def unet(num_classes: int, **kw) -> UNet:
    return UNet(num_classes, **kw)
