"""Architectures by name, in the manner of timm: each model file registers its constructor."""

from __future__ import annotations

from typing import Callable

import torch.nn as nn

from vinedata.errors import VineError

_MODELS: dict[str, Callable[..., nn.Module]] = {}


def register(name: str):
    """Decorator: make `fn(num_classes, **kw) -> nn.Module` available as `name`."""

    def deco(fn):
        if name in _MODELS:
            raise ValueError(f"model {name!r} registered twice")
        _MODELS[name] = fn
        return fn

    return deco


def list_models() -> list[str]:
    return sorted(_MODELS)


def create_model(name: str, num_classes: int, **kw) -> nn.Module:
    """Build architecture `name` from scratch (random weights; nothing is downloaded)."""
    if name not in _MODELS:
        raise VineError(f"unknown model {name!r}; choose from {', '.join(list_models())}")
    try:
        return _MODELS[name](num_classes=num_classes, **kw)
    except (TypeError, ValueError) as e:  # an unknown or out-of-range arch_kwargs entry
        raise VineError(f"model {name}: arch_kwargs {kw}: {e}") from None
