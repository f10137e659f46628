"""The command line's flags: one per ``Config`` field, the bounded number types, the process flags.

It keeps a few of the library's constants as copies (``tests/test_cli.py`` checks them) so that it
loads without NumPy or JAX.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import re
import typing

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.

DEFAULT_BENCH_HOURS = 20.0               # as pmsm_bench.DEFAULT_BENCH_HOURS (kept here: no numpy at load time)
RECIPES = ("learn", "paper")             # as recipe.RECIPES (kept here so that this module loads without JAX)
UNITS = {"max_phase": "rad", "sample_period_s": "s", "init_lr": "", "peak_lr": "", "end_lr": ""}
DATA_FIELDS = ("n_inputs", "n_targets")    # fixed by the data's columns: no flags
SEED_LIMIT = 2 ** 32                       # as config.SEED_LIMIT (kept here so that this module loads without JAX)
DIST_TIMEOUT_S = 120                       # as distributed.DEFAULT_TIMEOUT_S (kept here: no JAX at load time)


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _field_type(f: dataclasses.Field):
    from complexndm_core.model.config import Config

    hint = typing.get_type_hints(Config)[f.name]
    origin = typing.get_origin(hint)
    if origin is tuple:
        return int, "+"
    return hint, None


def add_config_flags(p: argparse.ArgumentParser) -> None:
    """One flag per Config field (but those the data decides), its default and unit in the help."""
    from complexndm_core.model.config import NOT_TRAINING, Config, field_help
    from complexndm_core.model.recurrence import MODES

    helps = field_help()
    g = p.add_argument_group("model and training (defaults: the paper's Table IV)")
    for f in dataclasses.fields(Config):
        if f.name in DATA_FIELDS + NOT_TRAINING:
            continue
        typ, nargs = _field_type(f)
        default = f.default
        unit = UNITS.get(f.name, "")
        shown = f"{default:.6g}" if isinstance(default, float) else default
        text = f"{helps.get(f.name, '')} (default: {shown}{' ' + unit if unit else ''})".replace("%", "%%")
        kw = {"type": typ, "default": None, "help": text, "dest": f"cfg_{f.name}"}
        if typ is bool:
            kw = {"action": argparse.BooleanOptionalAction, "default": None, "help": text, "dest": f"cfg_{f.name}"}
        if nargs:
            kw["nargs"] = nargs
        if f.name == "mode":
            kw["choices"] = list(MODES)
        g.add_argument("--" + f.name.replace("_", "-"), **kw)


def flag_name(field: str) -> str:
    return "--" + field.replace("_", "-")


def config_from_args(args):
    """The ``Config`` of the flags; a ``ValueError`` names the flag (``--max-phase must be ...``)."""
    from complexndm_core.model.config import Config

    changes = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    try:
        return Config(**changes)
    except ValueError as e:
        raise ValueError(flag_message(str(e))) from None


def flag_message(message: str) -> str:
    """A Config message with its leading field names as flags: ``r_min/r_max must ...`` ->
    ``--r-min/--r-max must ...``."""
    m = re.match(r"([a-z0-9_]+(?:/[a-z0-9_]+)*) ", message)
    if not m:
        return message
    return "/".join(flag_name(n) for n in m.group(1).split("/")) + message[m.end(1):]


def bounded_int(lo: int, hi: int | None = None):
    """An argparse type: an integer in ``[lo, hi)``; argparse names the flag in the message."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer (got {text!r})") from None
        if v < lo or (hi is not None and v >= hi):
            rng = f"in [{lo}, {hi - 1}]" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"must be an integer {rng} (got {text})")
        return v
    parse.__name__ = "integer"
    return parse


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (got {text!r})") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 (got {text})")
    return v


SEED = bounded_int(0, SEED_LIMIT)

def limit_flag(text: str) -> tuple[str, float]:
    """An argparse type: ``TARGET=°C``, e.g. ``stator_winding=120``."""
    name, eq, value = text.partition("=")
    if not (name and eq):
        raise argparse.ArgumentTypeError(f"expected TARGET=°C, e.g. stator_winding=120 (got {text!r})")
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a temperature after '=' (got {text!r})") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"the limit must be finite (got {text!r})")
    return name, v

def add_process_flags(p: argparse.ArgumentParser) -> None:
    """JAX's multi-process start (complexndm_core.training.distributed): every process runs the same command."""
    g = p.add_argument_group("several processes (jax.distributed; every process runs the same command)")
    g.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="address of process 0, which serves the coordinator on PORT "
                        "(default: $JAX_COORDINATOR_ADDRESS; unset: one process)")
    g.add_argument("--num-processes", type=bounded_int(1), default=None, metavar="N",
                   help="processes in the run (default: $JAX_NUM_PROCESSES)")
    g.add_argument("--process-id", type=bounded_int(0), default=None, metavar="I",
                   help="this process, 0 .. N-1; process 0 writes the run folder (default: $JAX_PROCESS_ID)")
    g.add_argument("--cluster", action="store_true",
                   help="read what is not given from the cluster's environment (SLURM, Open MPI, Kubernetes, "
                        "Cloud TPU), as jax.distributed.initialize() does")
    g.add_argument("--dist-timeout", type=bounded_int(1), default=DIST_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for every process to join, and after which a silent process counts as "
                        f"lost (default: {DIST_TIMEOUT_S})")


def config_flags(config) -> list[str]:
    """The flags that give ``config`` on top of ``Config()``'s values (``complexndm train --recipe
    paper`` then trains exactly ``config``): one per field that differs, in field order.
    ``ValueError`` for a field no flag sets (the data's, or model surgery's) that differs."""
    from complexndm_core.model.config import NOT_TRAINING

    defaults, out = type(config)(), []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if value == getattr(defaults, f.name):
            continue
        if f.name in DATA_FIELDS + NOT_TRAINING:
            raise ValueError(f"{f.name} has no flag: it is set by the data or by model surgery")
        flag = flag_name(f.name)
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            out += [flag, *map(str, value)]
        else:
            out += [flag, repr(value) if isinstance(value, float) else str(value)]
    return out
