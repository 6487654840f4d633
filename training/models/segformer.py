"""SegFormer (Xie et al. 2021) with the MiT-B0 encoder, written out in plain PyTorch.

MiT-B0 sizes: embedding widths (32, 64, 160, 256), depths (2, 2, 2, 2), heads (1, 2, 5, 8),
spatial-reduction ratios (8, 4, 2, 1), MLP ratio 4, overlapping patch embeddings (7x7/4,
then 3x3/2), Mix-FFN (a 3x3 depthwise convolution inside the MLP instead of positional
encodings), and the all-MLP decoder of width 256 predicting at 1/4 resolution. The paper's
Segformer was ImageNet-pretrained; here it is trained from scratch like the other three
(nothing is downloaded), which is known to hurt transformers most on small data.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from training.models.registry import register


class OverlapPatchEmbed(nn.Module):
    def __init__(self, cin: int, dim: int, k: int, stride: int):
        super().__init__()
        self.proj = nn.Conv2d(cin, dim, k, stride, k // 2)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        x = self.proj(x)
        h, w = x.shape[-2:]
        return self.norm(x.flatten(2).transpose(1, 2)), h, w


class EfficientAttention(nn.Module):
    """Self-attention whose keys/values come from a sequence shortened by `sr` per side."""

    def __init__(self, dim: int, heads: int, sr: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.sr = nn.Conv2d(dim, dim, sr, sr) if sr > 1 else None
        self.norm = nn.LayerNorm(dim) if sr > 1 else None

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        b, n, c = x.shape
        q = self.q(x).reshape(b, n, self.heads, c // self.heads).transpose(1, 2)
        kv = x
        if self.sr is not None:
            kv = self.sr(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
            kv = self.norm(kv)
        k, v = self.kv(kv).reshape(b, -1, 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class MixFFN(nn.Module):
    def __init__(self, dim: int, ratio: int = 4):
        super().__init__()
        hidden = dim * ratio
        self.fc1 = nn.Linear(dim, hidden)
        self.dw = nn.Conv2d(hidden, hidden, 3, 1, 1, groups=hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = self.fc1(x)
        b, n, c = x.shape
        x = self.dw(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
        return self.fc2(F.gelu(x))


class Block(nn.Module):
    def __init__(self, dim: int, heads: int, sr: int, ratio: int = 4):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = EfficientAttention(dim, heads, sr)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = MixFFN(dim, ratio)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), h, w)
        return x + self.ffn(self.norm2(x), h, w)


class Segformer(nn.Module):
    def __init__(self, num_classes: int, in_channels: int = 3,
                 dims: tuple[int, ...] = (32, 64, 160, 256), depths: tuple[int, ...] = (2, 2, 2, 2),
                 heads: tuple[int, ...] = (1, 2, 5, 8), sr_ratios: tuple[int, ...] = (8, 4, 2, 1),
                 decoder_dim: int = 256, dropout: float = 0.1):
        super().__init__()
        self.embeds = nn.ModuleList()
        self.stages = nn.ModuleList()
        self.norms = nn.ModuleList()
        cin = in_channels
        for i, dim in enumerate(dims):
            k, s = (7, 4) if i == 0 else (3, 2)
            self.embeds.append(OverlapPatchEmbed(cin, dim, k, s))
            self.stages.append(nn.ModuleList(Block(dim, heads[i], sr_ratios[i]) for _ in range(depths[i])))
            self.norms.append(nn.LayerNorm(dim))
            cin = dim
        self.linear = nn.ModuleList(nn.Linear(d, decoder_dim) for d in dims)
        self.fuse = nn.Sequential(nn.Conv2d(4 * decoder_dim, decoder_dim, 1, bias=False),
                                  nn.BatchNorm2d(decoder_dim), nn.ReLU(inplace=True))
        self.drop = nn.Dropout2d(dropout)
        self.cls = nn.Conv2d(decoder_dim, num_classes, 1)
        self.stride = 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        b = x.shape[0]
        feats = []
        for embed, blocks, norm in zip(self.embeds, self.stages, self.norms):
            x, h, w = embed(x)
            for blk in blocks:
                x = blk(x, h, w)
            x = norm(x).transpose(1, 2).reshape(b, -1, h, w)
            feats.append(x)
        quarter = feats[0].shape[-2:]
        ups = [F.interpolate(lin(f.flatten(2).transpose(1, 2)).transpose(1, 2)
                             .reshape(b, -1, *f.shape[-2:]), size=quarter, mode="bilinear",
                             align_corners=False)
               for lin, f in zip(self.linear, feats)]
        out = self.cls(self.drop(self.fuse(torch.cat(ups[::-1], 1))))
        return F.interpolate(out, size=size, mode="bilinear", align_corners=False)


@register("segformer")
def segformer(num_classes: int, **kw) -> Segformer:
    return Segformer(num_classes, **kw)
