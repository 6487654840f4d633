"""LightningCLI for the `vine` groups that train (`vine train`, `vine vigor`), as a library:
a CLI base class whose parser errors are one line, the checks that turn bad inputs into one
`VineError` line before a trainer is built (and logs), the command-line helpers both
commands use, and their modules' optimizer (`adamw_cosine`). The groups' own CLI classes (`training.lightning.VineCLI`,
`skeleton.vigor.learned.lightning.PWCLI`) add their subcommands' options.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Callable, Sequence

from vinedata.errors import VineError

SUBCOMMANDS = ("fit", "validate", "test", "predict")


def base_cli():
    """The CLI base class (imported on use: lightning loads in seconds)."""
    from lightning.pytorch.cli import LightningCLI

    class VineLightningCLI(LightningCLI):
        """One-line parser errors, two CPU threads, and a fit's checkpoint folder on stderr.

        Subclasses set `prog` (the command, for error lines) and `config_names` (shipped
        configs by name, or None).
        """

        prog = "vine"
        config_names: Callable[[], list[str]] | None = None

        def parse_arguments(self, parser, args) -> None:
            self._argv = list(args or [])
            with one_line_errors(parser, self._argv, self.prog, type(self).config_names):
                super().parse_arguments(parser, args)

        def _parse_ckpt_path(self) -> None:
            # re-parses with the checkpoint's hyper-parameters: its errors are the parser's too
            with one_line_errors(self.parser, self._argv, self.prog, type(self).config_names):
                super()._parse_ckpt_path()

        def before_instantiate_classes(self) -> None:
            import torch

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

    return VineLightningCLI


def run_cli(cli_class, model_class, datamodule_class, argv: Sequence[str], prog: str,
            defaults: dict, run: bool = True, relaunch: Sequence[str] | None = None):
    """Run `cli_class` on `argv` (subcommand first; none when `run` is False, which only
    builds the model, datamodule and trainer); returns the CLI object.

    `relaunch`: the `vine` arguments that reproduce this run (`["train", "fit", ...]`). A
    DDP fit's launcher starts the other ranks by running this process's command line again
    (`sys.argv`); with `relaunch` that is the `vine` command itself, without it (an
    in-process call) the ranks would get a bare `vine` and stop at its usage screen.
    """
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from lightning.pytorch.cli import SaveConfigCallback

    argv = list(argv)
    saved, sys.argv = sys.argv, sys.argv[:1] + list(relaunch or [])
    try:
        # Only a fit needs its config saved beside its checkpoints; for the other
        # subcommands LightningCLI would drop a config.yaml into the working directory.
        fit = bool(argv) and argv[0] == "fit"
        with warnings.catch_warnings():
            # argv is given explicitly; a longer sys.argv only serves the DDP launcher
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
            try:
                return cli_class(model_class, datamodule_class, args=argv, run=run,
                                 trainer_defaults=defaults,
                                 save_config_callback=SaveConfigCallback if fit else None,
                                 save_config_kwargs={"overwrite": True},
                                 parser_kwargs={"prog": prog, "exit_on_error": False},
                                 seed_everything_default=0)
            except MisconfigurationException as e:  # Lightning's refusal of a trainer setting
                raise VineError(f"trainer: {str(e).strip().splitlines()[0]}") from None
    finally:
        sys.argv = saved


def adamw_cosine(module) -> dict:
    """`configure_optimizers` of our LightningModules: AdamW (the module's `lr`,
    `weight_decay` hyper-parameters), cosine-annealed over the trainer's max_epochs, or over
    its max_steps (step by step) when a step budget is set."""
    import torch

    hp = module.hparams
    opt = torch.optim.AdamW(module.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
    trainer = module._trainer
    if trainer is not None and trainer.max_steps and trainer.max_steps > 0:
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=trainer.max_steps)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
    epochs = trainer.max_epochs if trainer is not None and trainer.max_epochs else 100
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


@contextlib.contextmanager
def one_line_errors(parser, argv: list[str], prog: str = "vine train",
                    config_names: Callable[[], list[str]] | None = None):
    """jsonargparse's errors (a usage screen, a tip, a multi-line message naming config keys
    such as `predict.out`) as one `VineError` line naming the command-line option."""
    from jsonargparse import ArgumentError

    try:
        yield
    except ArgumentError as e:
        raise VineError(error_line(str(e), parser, argv, prog, config_names)) from None


def _option(key: str, sub: str | None) -> str:
    return "--" + (key.removeprefix(sub + ".") if sub else key)


def _action(parser, sub: str | None, option: str):
    subs = getattr(parser, "_subcommands_action", None)
    p = subs._name_parser_map.get(sub, parser) if subs is not None and sub else parser
    return next((a for a in p._actions if option in a.option_strings), None)


def _is_bool(action) -> bool:
    return action is not None and str(action.metavar or "").startswith("{true,")


def error_line(message: str, parser, argv: list[str], prog: str = "vine train",
               config_names: Callable[[], list[str]] | None = None) -> str:
    """One line for a jsonargparse error `message` about command line `argv` of `prog`;
    `config_names` lists the shipped configs a bad --config could have meant."""
    sub = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    lines = [ln.strip() for ln in message.strip().splitlines() if ln.strip()]
    first = lines[0] if lines else message
    helps = f"({prog} {sub or ''} --help lists the options)".replace("  ", " ")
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
            shipped = f" (or a shipped config by name: {', '.join(config_names())})" \
                if config_names else ""
            return f"--config: {' '.join(lines)}{shipped}"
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
    import torch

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


def check_checkpoint(path: str | os.PathLike) -> None:
    """A readable Lightning checkpoint, or one VineError line (LightningCLI's own loader
    answers a corrupt file with an unpickler traceback)."""
    import torch

    if not Path(path).is_file():
        raise VineError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # corrupt, truncated or foreign files fail in many ways
        raise VineError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or "state_dict" not in ck:
        raise VineError(f"{path}: not a Lightning checkpoint (no state_dict)")


LIGHTNING_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric")


def quiet_lightning(verbose: bool) -> None:
    """Lightning's loggers at WARNING (their INFO lines hidden) unless `verbose`."""
    import importlib
    import logging

    importlib.import_module("lightning.pytorch")  # it sets its loggers' levels on import
    for name in LIGHTNING_LOGGERS:
        logging.getLogger(name).setLevel(logging.INFO if verbose else logging.WARNING)


def flag(argv: list[str], name: str) -> str | None:
    """The value of the first `name VALUE` or `name=VALUE` in `argv`."""
    for i, a in enumerate(argv):
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
    return None


def rewrite(argv: list[str], name: str, fn: Callable[[str], str]) -> list[str]:
    """`argv` with every value of flag `name` replaced by `fn(value)`."""
    out = list(argv)
    for i, a in enumerate(out):
        if a.startswith(name + "="):
            out[i] = f"{name}={fn(a.split('=', 1)[1])}"
        elif a == name and i + 1 < len(out):
            out[i + 1] = fn(out[i + 1])
    return out
