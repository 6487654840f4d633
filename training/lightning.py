"""The LightningCLI of `vine train fit|validate|test|predict`, as a library: the CLI class with
the masks-file options of predict, the checkpoints every fit keeps (and the line that names
their folder), and the checks that turn bad inputs, the parser's errors included, into one
`VineError` line before LightningCLI builds (and logs) a trainer.

Used by the command (`training.commands.lightning`) and by the comparison study
(`training.compare`), which builds the same trainer without running it.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import warnings
from pathlib import Path

import torch
from jsonargparse import ActionYesNo
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from vinedata.errors import VineError

SUBCOMMANDS = ("fit", "validate", "test", "predict")


def default_callbacks() -> list:
    """Checkpoints kept by every fit: the best by validation macro F1, and the last."""
    # Two callbacks: since Lightning 2.6 `save_last=True` refreshes last.ckpt only in epochs
    # where a top-k checkpoint was written, i.e. not after an epoch that did not improve.
    return [ModelCheckpoint(monitor="val/macro_f1", mode="max", save_top_k=1,
                            filename="best-{epoch:03d}", auto_insert_metric_name=False),
            ModelCheckpoint(monitor=None, save_top_k=1, filename="last")]


class VineCLI(LightningCLI):
    """LightningCLI over `SegModule` and `VineDataModule`; predict writes a masks file."""

    masks_writer = None  # the predict run's MasksFileWriter (what it wrote), else None

    def _prepare_subcommand_parser(self, klass, subcommand, **kwargs):
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":
            # The masks file options; every other predict option is LightningCLI's.
            parser.add_argument("--out", type=str, required=True,
                                help="the masks file to write (.h5)")
            parser.add_argument("--dilate", type=float, default=0.0,
                                help="dilation for precision cutoff in pixels (0 = off)")
            # Flags as in every other vine command: a bare `--overwrite` is true (LightningCLI's
            # own booleans take a value; `--overwrite true` is accepted too).
            parser.add_argument("--probabilities", action=ActionYesNo, nargs="?", default=False,
                                help="also store float16 class probabilities")
            parser.add_argument("--overwrite", action=ActionYesNo, nargs="?", default=False,
                                help="replace an existing masks file")
        return parser

    def parse_arguments(self, parser, args) -> None:
        from vinedata.atomic import check_writable

        self._argv = list(args or [])
        with one_line_errors(parser, self._argv):
            super().parse_arguments(parser, args)
        if self.config.get("subcommand") == "predict":
            cfg = self.config["predict"]
            check_writable(cfg["out"], cfg["overwrite"])  # before anything is built or logged

    def _parse_ckpt_path(self) -> None:
        # re-parses with the checkpoint's hyper-parameters: its errors are the parser's too
        with one_line_errors(self.parser, self._argv):
            super()._parse_ckpt_path()

    def before_instantiate_classes(self) -> None:
        # Two CPU threads by default: the machines this runs on are shared (set
        # VINE_TORCH_THREADS to change it); GPUs are unaffected.
        torch.set_num_threads(int(os.environ.get("VINE_TORCH_THREADS", "2")))

    def after_fit(self) -> None:
        """Say where the checkpoints went (stderr, like every progress line)."""
        folders = dict.fromkeys(cb.dirpath for cb in self.trainer.checkpoint_callbacks
                                if getattr(cb, "dirpath", None))
        if not self.trainer.is_global_zero:
            return
        for folder in folders:
            names = sorted(p.name for p in Path(folder).glob("*.ckpt"))
            sys.stderr.write(f"checkpoints in {folder}: {', '.join(names) or 'none'}\n")

    def before_predict(self) -> None:
        from training.predict import MasksFileWriter

        cfg = self.config["predict"]
        self.masks_writer = MasksFileWriter(cfg["out"], self.datamodule.path,
                                            dilate_px=cfg["dilate"],
                                            probabilities=cfg["probabilities"],
                                            overwrite=cfg["overwrite"],
                                            params={"ckpt": cfg.get("ckpt_path"),
                                                    "arch": self.model.hparams.arch})
        self.trainer.callbacks.append(self.masks_writer)


def run_lightning(argv: list[str], run: bool = True, relaunch: list[str] | None = None) -> VineCLI:
    """Run LightningCLI on `argv` (subcommand first; none when `run` is False, which only
    builds the model, datamodule and trainer); returns the CLI object.

    `relaunch`: the `vine` arguments that reproduce this run (`["train", "fit", ...]`). A
    DDP fit's launcher starts the other ranks by running this process's command line again
    (`sys.argv`); with `relaunch` that is `vine train fit ...` itself, without it (an
    in-process call) the ranks would get a bare `vine` and stop at its usage screen.
    """
    from training.data import VineDataModule
    from training.module import SegModule

    if argv and argv[0] == "predict":
        # Predicting needs no logger folder or checkpoints.
        defaults = {"logger": False, "enable_checkpointing": False}
    else:
        defaults = {"callbacks": default_callbacks()}
    saved, sys.argv = sys.argv, sys.argv[:1] + list(relaunch or [])
    try:
        # Only a fit needs its config saved beside its checkpoints; for the other
        # subcommands LightningCLI would drop a config.yaml into the working directory.
        fit = bool(argv) and argv[0] == "fit"
        with warnings.catch_warnings():
            # argv is given explicitly; a longer sys.argv only serves the DDP launcher
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
            try:
                return VineCLI(SegModule, VineDataModule, args=argv, run=run,
                               trainer_defaults=defaults,
                               save_config_callback=SaveConfigCallback if fit else None,
                               save_config_kwargs={"overwrite": True},
                               parser_kwargs={"prog": "vine train", "exit_on_error": False},
                               seed_everything_default=0)
            except MisconfigurationException as e:  # Lightning's refusal of a trainer setting
                raise VineError(f"trainer: {str(e).strip().splitlines()[0]}") from None
    finally:
        sys.argv = saved


@contextlib.contextmanager
def one_line_errors(parser, argv: list[str]):
    """jsonargparse's errors (a usage screen, a tip, a multi-line message naming config keys
    such as `predict.out`) as one `VineError` line naming the command-line option."""
    from jsonargparse import ArgumentError

    try:
        yield
    except ArgumentError as e:
        raise VineError(error_line(str(e), parser, argv)) from None


def _option(key: str, sub: str | None) -> str:
    return "--" + (key.removeprefix(sub + ".") if sub else key)


def _action(parser, sub: str | None, option: str):
    subs = getattr(parser, "_subcommands_action", None)
    p = subs._name_parser_map.get(sub, parser) if subs is not None and sub else parser
    return next((a for a in p._actions if option in a.option_strings), None)


def _is_bool(action) -> bool:
    return action is not None and str(action.metavar or "").startswith("{true,")


def error_line(message: str, parser, argv: list[str]) -> str:
    """One line for a jsonargparse error `message` about command line `argv`."""
    sub = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    lines = [ln.strip() for ln in message.strip().splitlines() if ln.strip()]
    first = lines[0] if lines else message
    helps = f"(vine train {sub or ''} --help lists the options)".replace("  ", " ")
    if m := re.match(r"the following arguments are required: (.+)", first):
        what = []
        for option in (_option(k.strip(), sub) for k in m.group(1).split(",")):
            action = _action(parser, sub, option)
            what.append(f"{option}: {action.help.rstrip('.')}" if action and action.help
                        else option)
        return f"missing {'; '.join(what)}"
    if m := re.match(r"argument (--[^/\s]+)\S*: invalid \w+ value: (.*)", first):
        option, value = m.groups()
        if _is_bool(_action(parser, sub, option)) or "_boolean_type" in first:
            return f"{option} takes true or false, not {value}"
        return f"{option}: invalid value {value}"
    if m := re.match(r'Parser key "([^"]+)":\s*(.*)', first):
        option = _option(m.group(1), sub)
        lines = [m.group(2)] + lines[1:] if m.group(2) else lines[1:]
        given = re.search(r"(?:Given value|Got value): (.*)", message)
        value = f", not {given.group(1).strip()!r}" if given else ""
        if "<class 'bool'>" in message:
            return f"{option} takes true or false{value}"
        if m.group(1) == "config":
            from training.shipped import config_names

            return f"--config: {' '.join(lines)} (or a shipped config by name: " \
                   f"{', '.join(config_names())})"
        types = [t for t in re.findall(r"Expected a <class '([\w.]+)'>", message)
                 if t != "NoneType"]
        if types:
            return f"{option} takes {' or '.join(dict.fromkeys(types))}{value}"
        return f"{option}: {' '.join(lines) or first}"
    if m := re.match(r"argument (--\S+): expected one argument", first):
        option = m.group(1)
        if _is_bool(_action(parser, sub, option)):
            return f"{option} takes a value: {option} true or {option} false"
        return f"{option} takes a value"
    if first.startswith("unrecognized arguments"):
        return f"{first} {helps}"
    return " ".join(lines)


def check_devices(accelerator: str | None, devices: str | None) -> None:
    """`--trainer.accelerator` / `--trainer.devices` this machine can honour, or one
    VineError line, before a trainer (or any DDP rank) exists."""
    acc = (accelerator or "auto").lower()
    if acc in ("gpu", "cuda") and not torch.cuda.is_available():
        raise VineError(f"--trainer.accelerator {accelerator}: this machine has no CUDA GPU "
                        "(use --trainer.accelerator cpu)")
    if devices is None or devices.strip().lower() in ("auto", "-1"):
        return
    try:
        n = int(devices)
    except ValueError:  # a list of device indices, e.g. [0, 1]: Lightning checks those
        return
    if n < 1:
        raise VineError(f"--trainer.devices {devices}: give a positive number of devices")
    if acc in ("gpu", "cuda") or (acc == "auto" and torch.cuda.is_available()):
        have, what = torch.cuda.device_count(), "CUDA GPU"
    else:
        have, what = os.cpu_count() or 1, "CPU core"
    if n > have:
        raise VineError(f"--trainer.devices {n}: this machine has {have} {what}"
                        f"{'s' if have != 1 else ''}; use at most {have}")


def check_dataset(path: str | os.PathLike) -> None:
    """A dataset file with at least one scan, or one VineError line."""
    from vinedata.store import VineFile

    with VineFile(path, kind="dataset") as vf:
        if not vf.scan_ids:
            raise VineError(f"{path}: the dataset has no scans")


def check_checkpoint(path: str | os.PathLike) -> None:
    """A readable Lightning checkpoint, or one VineError line (LightningCLI's own loader
    answers a corrupt file with an unpickler traceback)."""
    if not Path(path).is_file():
        raise VineError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # corrupt, truncated or foreign files fail in many ways
        raise VineError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or "state_dict" not in ck:
        raise VineError(f"{path}: not a Lightning checkpoint (no state_dict)")
