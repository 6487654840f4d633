"""Segmentation architectures, one file each, built from scratch; `create_model(name, C)`."""

from training.models import bisenet, fcn, segformer, unet
from training.models.registry import create_model, list_models, register

__all__ = ["create_model", "list_models", "register"]
