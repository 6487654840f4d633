"""Learned pruning-weight predictors by name: a 3-D point model and a 2-D view model.

    create_pw_model(name, n_features, **kw) -> nn.Module
    model(batch) -> (B,) the standardised pruning weight

Both read one batch of `skeleton.vigor.dataset.PruningWeightDataset` items: `points`
(B, P, 3) world metres with `point_classes` (B, P), `views` (B, 14, h, w) cane share per
block, and `features` (B, F) z-scored five features (the side input, on by default: a
resampled cloud of P points no longer says how many points the vine had).

- `pointnet`: PointNet (Qi et al., CVPR 2017) without the input transforms: a shared
  per-point MLP over xyz + class one-hot, max- and mean-pooled, then an MLP head.
- `viewcnn`: a small CNN shared by the 14 views, sum-pooled over each view (a sum, not a
  mean: wood mass adds up over the image), the 14 view vectors concatenated (the slider
  position is the order), then an MLP head.
"""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn

from vinedata.errors import VineError

_MODELS: dict[str, Callable[..., nn.Module]] = {}
N_VIEWS = 14


def register(name: str):
    """Decorator: make `fn(n_features, **kw) -> nn.Module` available as `name`."""

    def deco(fn):
        if name in _MODELS:
            raise ValueError(f"pruning-weight model {name!r} registered twice")
        _MODELS[name] = fn
        return fn

    return deco


def list_pw_models() -> list[str]:
    return sorted(_MODELS)


def create_pw_model(name: str, n_features: int = 5, **kw) -> nn.Module:
    """Build predictor `name` from scratch (random weights; nothing is downloaded)."""
    if name not in _MODELS:
        raise VineError(f"unknown pruning-weight model {name!r}; choose from "
                        f"{', '.join(list_pw_models())}")
    try:
        return _MODELS[name](n_features=n_features, **kw)
    except (TypeError, ValueError) as e:  # an unknown or out-of-range arch_kwargs entry
        raise VineError(f"pruning-weight model {name}: arch_kwargs {kw}: {e}") from None


class Head(nn.Module):
    """MLP on [embedding, features], plus (`linear_skip`) a linear term in the features: the
    model is the linear five-feature model plus what the network learns beyond it."""

    def __init__(self, width: int, n_features: int, use_features: bool, dropout: float,
                 linear_skip: bool):
        super().__init__()
        self.use_features = use_features
        n_in = width + (n_features if use_features else 0)
        self.mlp = nn.Sequential(nn.Linear(n_in, 128), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 1))
        self.skip = nn.Linear(n_features, 1) if linear_skip and use_features else None

    def forward(self, z: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        out = self.mlp(torch.cat([z, features], dim=1) if self.use_features else z)
        if self.skip is not None:
            out = out + self.skip(features)
        return out.squeeze(1)


class PointNetRegressor(nn.Module):
    """Shared MLP (3 + 2 -> widths) per point, max + mean pooling, MLP head."""

    inputs = ("points", "point_classes", "features")

    def __init__(self, n_features: int = 5, widths: tuple[int, ...] = (64, 128, 256),
                 use_features: bool = True, dropout: float = 0.1, linear_skip: bool = False):
        super().__init__()
        layers, c = [], 5
        for w in widths:
            layers += [nn.Conv1d(c, w, 1), nn.BatchNorm1d(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)
        self.head = Head(2 * c, n_features, use_features, dropout, linear_skip)

    def forward(self, batch: dict) -> torch.Tensor:
        from vinedata import format as F

        pts = batch["points"]  # (B, P, 3), metres, the post at the origin
        cls = batch["point_classes"]
        onehot = torch.stack([cls == F.CANE, cls == F.CORDON], dim=-1).to(pts.dtype)
        x = self.mlp(torch.cat([pts, onehot], dim=-1).transpose(1, 2))  # (B, C, P)
        return self.head(torch.cat([x.amax(dim=2), x.mean(dim=2)], dim=1), batch["features"])


class ViewCNNRegressor(nn.Module):
    """A CNN shared by the 14 views, summed over each view, views concatenated, MLP head."""

    inputs = ("views", "features")

    def __init__(self, n_features: int = 5, channels: tuple[int, ...] = (16, 32, 32),
                 use_features: bool = True, dropout: float = 0.1, linear_skip: bool = False):
        super().__init__()
        layers, c = [], 1
        for i, w in enumerate(channels):
            layers += [nn.Conv2d(c, w, 3, padding=1), nn.ReLU()]
            if i < len(channels) - 1:
                layers.append(nn.AvgPool2d(2, ceil_mode=True))
            c = w
        self.cnn = nn.Sequential(*layers)
        self.width = c
        self.head = Head(N_VIEWS * c, n_features, use_features, dropout, linear_skip)

    def forward(self, batch: dict) -> torch.Tensor:
        v = batch["views"].float()  # (B, 14, h, w), share of cane pixels per cell
        b, n, h, w = v.shape
        if n != N_VIEWS:
            raise VineError(f"viewcnn: expected {N_VIEWS} views, got {n}")
        x = self.cnn(v.reshape(b * n, 1, h, w))
        # sum over the cells: the more cane in view, the larger; divided by a fixed cell
        # count (a 26 x 22 test image's) so the scale does not depend on the batch
        z = x.sum(dim=(2, 3)).reshape(b, n * self.width) / 572.0
        return self.head(z, batch["features"])


@register("pointnet")
def pointnet(n_features: int = 5, **kw) -> nn.Module:
    return PointNetRegressor(n_features=n_features, **kw)


@register("viewcnn")
def viewcnn(n_features: int = 5, **kw) -> nn.Module:
    return ViewCNNRegressor(n_features=n_features, **kw)


__all__ = ["PointNetRegressor", "ViewCNNRegressor", "create_pw_model", "list_pw_models",
           "register"]
