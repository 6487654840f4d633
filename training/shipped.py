"""What ships inside the package: the YAML configs (`training/configs/`) and the small trained
checkpoints (`training/checkpoints/`, model cards in the repository's `checkpoints/README.md`),
found with `importlib.resources` so an installed wheel finds them as the checkout does.

Where a command takes a checkpoint or config path, a shipped one can also be named:
`--ckpt_path unet-synth`, `--config unet-quick`. A file that exists always wins over a name.
"""

from __future__ import annotations

import atexit
import contextlib
import os
from importlib import resources
from pathlib import Path

from vinedata.errors import VineError

CHECKPOINT_SUFFIX = ".ckpt"
CONFIG_SUFFIX = ".yaml"
DEFAULT_CHECKPOINT = "unet-synth"

# `as_file` only copies when the package is not on a file system (a zip); the copies live
# until the process ends, because LightningCLI and torch.load want a real path.
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def _folder(name: str):
    return resources.files("training") / name


def _names(folder: str, suffix: str) -> list[str]:
    return sorted(f.name.removesuffix(suffix) for f in _folder(folder).iterdir()
                  if f.name.endswith(suffix))


def _path(folder: str, suffix: str, name: str) -> Path:
    item = _folder(folder) / (name if name.endswith(suffix) else name + suffix)
    if not item.is_file():
        kind = "checkpoint" if suffix == CHECKPOINT_SUFFIX else "config"
        raise VineError(f"no shipped {kind} {name!r}; shipped: "
                        f"{', '.join(_names(folder, suffix)) or 'none'}")
    if isinstance(item, Path):
        return item
    return _extracted.enter_context(resources.as_file(item))


def checkpoint_names() -> list[str]:
    """Names of the shipped checkpoints (`unet-synth`, ...)."""
    return _names("checkpoints", CHECKPOINT_SUFFIX)


def config_names() -> list[str]:
    """Names of the shipped configs (`unet-quick`, `fcn-full`, ...)."""
    return _names("configs", CONFIG_SUFFIX)


def checkpoint_path(name: str = DEFAULT_CHECKPOINT) -> Path:
    """The file of a shipped checkpoint, by name (with or without `.ckpt`)."""
    return _path("checkpoints", CHECKPOINT_SUFFIX, name)


def config_path(name: str) -> Path:
    """The file of a shipped config, by name (with or without `.yaml`)."""
    return _path("configs", CONFIG_SUFFIX, name)


def _is_name(value: str, names: list[str], suffix: str) -> bool:
    # a bare name only: anything with a folder in it is a path the user meant
    return os.sep not in value and "/" not in value and value.removesuffix(suffix) in names


def resolve_checkpoint(value: str | os.PathLike) -> str:
    """`value` itself when it is an existing file or not a shipped name, else the shipped file."""
    value = os.fspath(value)
    if not _is_name(value, checkpoint_names(), CHECKPOINT_SUFFIX) or Path(value).is_file():
        return value
    return str(checkpoint_path(value))


def resolve_config(value: str | os.PathLike) -> str:
    """`value` itself when it is an existing file or not a shipped name, else the shipped file."""
    value = os.fspath(value)
    if not _is_name(value, config_names(), CONFIG_SUFFIX) or Path(value).is_file():
        return value
    return str(config_path(value))
