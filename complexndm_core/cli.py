"""The ``complexndm`` command line: train, evaluate, diagnose, synth, rerun, bench, sweep, whatif and app.

Every error a user can cause (bad flags, bad data, a corrupt run, a busy run folder) ends with exit
code 2 and one line on stderr; a run whose loss turns NaN, or an evaluation that gives non-finite
metrics, ends with exit code 1 and one line. SIGINT and SIGTERM end a command with 130 and 143.

Signals: the handlers only record the signal (:class:`Signals`). Raising from a handler is unsafe
here: Python runs a handler at whatever bytecode comes next, which may be inside JAX's garbage
collection callback (the exception is then swallowed) or inside Python code that XLA calls back
while it compiles; the exception then unwinds through the compiler, and JAX's exit-time clean-up
of the half-built backend segfaults. Training polls the recorded signal at its safe points (after
loading, after compiling, before every step) and ends there. A second signal exits at once.

This module imports no JAX at load time, so that its handlers are in place before JAX starts.
"""
from __future__ import annotations

import argparse
import dataclasses
import ipaddress
import math
import os
import re
import signal
import sys
import time
import typing
from pathlib import Path

STARTED = time.perf_counter()            # the process's start, near enough: what `bench --budget-s` counts from

# Imports inside functions: this module imports nothing but the standard library at load time, so its
# signal handlers are in place within a few milliseconds of start-up (see the module docstring), and each
# command loads only what it runs (training, benchmark, sweeps, Rerun), so --help stays quick.

DEFAULT_BENCH_HOURS = 20.0               # as pmsm_bench.DEFAULT_BENCH_HOURS (kept here: no numpy at load time)
RECIPES = ("learn", "paper")             # as recipe.RECIPES (kept here so that this module loads without JAX)
UNITS = {"max_phase": "rad", "sample_period_s": "s", "init_lr": "", "peak_lr": "", "end_lr": ""}
DATA_FIELDS = ("n_inputs", "n_targets")    # fixed by the data's columns: no flags
SEED_LIMIT = 2 ** 32                       # as config.SEED_LIMIT (kept here so that this module loads without JAX)
MAX_UPLOAD_MB = 512                        # the Train page's CSV upload limit
# The explorer's server options (as .streamlit/config.toml, which Streamlit reads only from the current
# folder): `complexndm app` passes them as flags, so they hold wherever it starts.
APP_OPTIONS = {"server.address": "127.0.0.1", "server.maxUploadSize": MAX_UPLOAD_MB,
               "browser.gatherUsageStats": False, "client.toolbarMode": "viewer"}
HOST_ENV = "COMPLEXNDM_APP_HOST"           # the address `complexndm app --host` asked for (the app reads it)
DIST_TIMEOUT_S = 120                       # as distributed.DEFAULT_TIMEOUT_S (kept here: no JAX at load time)
MULTI_PROCESS_COMMANDS = ("train", "sweep")


class Interrupted(Exception):
    """SIGINT or SIGTERM was received; raised at a safe point, never from the handler."""

    def __init__(self, signum: int, where: str, verb: str = "interrupted"):
        self.signum, self.where = signum, where
        super().__init__(f"{verb} by {signal.Signals(signum).name} {where}")


class Signals:
    """Records SIGINT and SIGTERM instead of raising (see the module docstring); a second one exits
    at once with 128 + its number."""

    def __init__(self):
        self.received: int | None = None
        self.collective = None          # in a multi-process run: distributed.agree_max
        self._old = {}

    def install(self) -> None:
        """Handle SIGINT and SIGTERM, but one this process was started ignoring (a background job of
        a non-interactive shell ignores SIGINT), as Python itself does."""
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is not signal.SIG_IGN:
                self._old.setdefault(s, signal.signal(s, self._on_signal))   # again: the first one's kept

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def _on_signal(self, signum, frame) -> None:   # only os.write and os._exit: safe at any bytecode
        name = signal.Signals(signum).name
        if self.received is not None:
            os.write(2, f"complexndm: {name} again: exiting now\n".encode())
            os._exit(128 + signum)
        self.received = signum
        os.write(2, f"complexndm: {name} received: stopping at the next safe point "
                    f"(send it again to exit at once)\n".encode())

    def agreed(self) -> int | None:
        """The signal this process received, or in a multi-process run the one any process received
        (a collective: every process asks at the same points, so all of them stop at the same one)."""
        if self.collective is None:
            return self.received
        return self.collective(self.received or 0) or None

    def check(self, where: str) -> None:
        """Raise :class:`Interrupted` if a signal has been received (``where``: 'while loading the data')."""
        signum = self.agreed()
        if signum is not None:
            raise Interrupted(signum, where)


class StopOnSignal:
    """A ``train.Callback`` (duck-typed, so that this module loads without JAX) that ends training at
    the next step once a signal is recorded, and before the first step when one came while setting
    up or compiling."""

    def __init__(self, signals: Signals):
        self.signals = signals

    def should_stop(self) -> bool:
        return self.signals.agreed() is not None

    def on_phase(self, phase: str, info: dict) -> None:
        where = {"compiling": "while setting up the run", "training": "while compiling"}.get(phase)
        if where:
            self.signals.check(where + ", before the first training step")

    def on_step(self, record: dict) -> None:
        pass

    on_epoch = on_snapshot = on_end = on_step


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _field_type(f: dataclasses.Field):
    from complexndm_core.config import Config

    hint = typing.get_type_hints(Config)[f.name]
    origin = typing.get_origin(hint)
    if origin is tuple:
        return int, "+"
    return hint, None


def add_config_flags(p: argparse.ArgumentParser) -> None:
    """One flag per Config field (but those the data decides), its default and unit in the help."""
    from complexndm_core.config import NOT_TRAINING, Config, field_help
    from complexndm_core.recurrence import MODES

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
    from complexndm_core.config import Config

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


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="complexndm", description="complexNDM: train, evaluate and inspect complex neural "
                                               "dynamics models of PMSM temperatures.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("train", help="train a model and write a run folder",
                       description="Train a complexNDM on the built-in PMSM bench or a Kaggle-format CSV.")
    t.add_argument("--data", default="synthetic",
                   help="'synthetic' (the built-in PMSM thermal bench) or the path of a Kaggle-format "
                        "measures_v2.csv (default: synthetic)")
    t.add_argument("--bench-hours", type=positive_float, default=DEFAULT_BENCH_HOURS,
                   help="hours of 2 Hz bench data to simulate when --data is synthetic (default: 20 h)")
    t.add_argument("--bench-seed", type=SEED, default=0, help="seed of the bench's drive cycles (default: 0)")
    t.add_argument("--out", default=None,
                   help="run folder to write; it must be empty or new (default: <time>-<random suffix> in the "
                        "runs folder, $COMPLEXNDM_RUNS_DIR or ~/.local/share/complexndm/runs)")
    t.add_argument("--overwrite", action="store_true",
                   help="empty the --out folder first when it already holds files (never while another run uses it)")
    t.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    t.add_argument("--rerun", nargs="?", const="spawn", default=None, metavar="URL|FILE.rrd",
                   help="show the training live in Rerun: losses, validation RMSE, the eigenvalues and, at every "
                        "snapshot, the hidden states of one validation window; alone it spawns a viewer on "
                        "127.0.0.1 (with no display, it serves the web viewer on 127.0.0.1 and prints its page), "
                        "with a URL (rerun+http://127.0.0.1:9876/proxy) it sends to a running viewer, "
                        "with a file name ending in .rrd it writes the recording there")
    t.add_argument("--recipe", choices=list(RECIPES), default="learn",
                   help="'learn' (default): epochs, batch size, peak lr, scale_fu_init, eigen_lr_scale and "
                        "short_epochs that you do not set "
                        "follow complexndm_core.recipe's rule, sized so that the run learns; 'paper': "
                        "Config()'s values, the paper's Table IV, exactly")
    add_process_flags(t)
    add_config_flags(t)

    e = sub.add_parser("evaluate", help="test metrics of a saved run, per target (as Table III)")
    e.add_argument("run", help="run folder")
    e.add_argument("--which", choices=["best", "last"], default="best", help="parameters to use (default: best)")
    e.add_argument("--data", default=None, help="evaluate on this CSV instead of the run's own data")

    d = sub.add_parser("diagnose", help="where a run errs: RMSE by step in the window, by operating point, "
                                        "the worst windows, beside persistence and the linear baseline")
    d.add_argument("run", help="run folder")
    d.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters to use (default: best)")
    d.add_argument("--k", type=bounded_int(1), nargs="+", default=None,
                   help="steps k in the window for the table (default: 1, L/4, L/2 and L)")
    d.add_argument("--bins", type=bounded_int(1, 101), default=8, help="bins per operating axis (default: 8)")
    d.add_argument("--worst", type=bounded_int(1, 1001), default=10, help="windows in the worst-window ranking "
                                                                        "(default: 10)")
    d.add_argument("--json", action="store_true", help="print every number as one JSON object")

    s = sub.add_parser("synth", help="write the built-in PMSM bench data as a Kaggle-format CSV")
    s.add_argument("--out", required=True, help="CSV file to write")
    s.add_argument("--hours", type=positive_float, default=DEFAULT_BENCH_HOURS, help="hours of 2 Hz data (default: 20 h)")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the drive cycles (default: 0)")
    s.add_argument("--profiles", type=bounded_int(4), default=None, metavar="N",
                   help="exactly N profiles whose lengths spread as the real set's (its 185 h are 69 profiles of "
                        "about 20 minutes to 6 hours); default: sessions of 0.5-3 h")

    r = sub.add_parser("rerun", help="stream a model's hidden states over a profile to Rerun (.rrd file or a viewer)",
                       description="Log a model's hidden-state trajectories (complex plane, Re/Im/|x|), its "
                                   "temperature estimates against the measurements and the inputs over one "
                                   "profile to Rerun: an .rrd file (--save) or a running viewer (--connect).")
    r.add_argument("run", help="run folder, or the word 'fresh' for a freshly initialised model "
                               "(write ./fresh for a folder of that name)")
    r.add_argument("--profile", type=bounded_int(0), default=65, help="profile id (default: 65, a test profile)")
    r.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters of the run to use (default: best)")
    r.add_argument("--seed", type=SEED, default=0, help="PRNG seed of a fresh model's initialisation (default: 0)")
    r.add_argument("--bench-hours", type=positive_float, default=DEFAULT_BENCH_HOURS,
                   help="hours of bench data a fresh model is run on (default: 20 h)")
    r.add_argument("--bench-seed", type=SEED, default=0, help="seed of a fresh model's bench data (default: 0)")
    r.add_argument("--save", metavar="PATH", default=None, help="write the recording to this .rrd file")
    r.add_argument("--connect", metavar="URL", default=None,
                   help="send the recording to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    r.add_argument("--training", action="store_true",
                   help="include the run's training log (losses, learning rate, eigenvalues; timeline train_step)")
    r.add_argument("--inputs", choices=["normalised", "physical"], default="normalised",
                   help="units of the logged inputs (default: normalised)")
    add_bench_sweep_parsers(sub)
    add_whatif_parser(sub)

    a = sub.add_parser("app", help="start the explorer (Streamlit) on 127.0.0.1, from any folder",
                       description="Start the complexNDM Explorer with the project's server options: bound to "
                                   "127.0.0.1, usage statistics off, whichever folder it starts from.")
    a.add_argument("--host", default=None, metavar="ADDR",
                   help="serve on ADDR instead of 127.0.0.1 (a LAN address, say); anyone who can "
                        "reach it can read server paths and start training jobs")
    a.add_argument("--port", type=bounded_int(1, 65536), default=8501, help="port (default: 8501)")
    for command in sub.choices.values():
        command.add_argument("--no-compile-cache", action="store_true",
                             help="compile every program afresh: no persistent JAX compilation cache (default: "
                                  "jax-cache beside the runs folder; $JAX_COMPILATION_CACHE_DIR, when set, wins; "
                                  "$COMPLEXNDM_NO_COMPILE_CACHE=1 turns it off too)")
    return p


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


def add_whatif_parser(sub) -> None:
    """The ``whatif`` subcommand (complexndm_core.whatif)."""
    w = sub.add_parser("whatif", help="a run's temperatures over a drive cycle you make up, with the baselines",
                       description="Estimate the four temperatures over a drive cycle (a CSV of segments: "
                                   "duration_s, motor_speed, torque, coolant, ambient; or 2 Hz rows in the "
                                   "Kaggle columns) from held start temperatures, beside the linear baseline "
                                   "and persistence, and the bench's true temperatures when the run was "
                                   "trained on the bench. Warns where the cycle leaves the training range.")
    w.add_argument("run", help="run folder")
    w.add_argument("--cycle", required=True, help="the drive cycle, a CSV file (see the README)")
    w.add_argument("--out", default=None, help="write the estimates to this CSV file")
    w.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters of the run to use (default: best)")
    w.add_argument("--start", type=float, nargs=4, metavar=("PM", "YOKE", "TOOTH", "WINDING"), default=None,
                   help="start temperatures, °C (default: a recorded cycle's first measured ones, else the "
                        "first coolant temperature for all four)")
    w.add_argument("--limit", type=limit_flag, action="append", default=[], metavar="TARGET=°C",
                   help="report when TARGET first reaches this temperature (repeatable), e.g. stator_winding=120")
    w.add_argument("--anchor", action="store_true",
                   help="start every window from a recorded cycle's measured temperatures (the Predictions "
                        "page's protocol) instead of the estimates")


def add_bench_sweep_parsers(sub) -> None:
    """The ``bench`` and ``sweep`` subcommands (complexndm_core.benchmark, complexndm_core.sweeps)."""
    from complexndm_core.benchmark import BENCH_MODES, LENGTHS, MULTI_KS
    from complexndm_core.sweeps import DEFAULT_CHUNKS, DEFAULT_SEEDS, REGIME_HELP, SWEEPS

    b = sub.add_parser("bench", help="time the training step of every recurrence mode against estimation length",
                       description="Time one full training step (median after compilation), its compile time, "
                                   "the forward pass and the memory of every recurrence mode at Table IV's shape, "
                                   "on whatever device JAX sees, against the device's matmul rate (Fig. 10).")
    b.add_argument("--lengths", type=int, nargs="+", default=list(LENGTHS),
                   help=f"estimation lengths (default: {' '.join(map(str, LENGTHS))})")
    b.add_argument("--modes", nargs="+", choices=list(BENCH_MODES), default=list(BENCH_MODES),
                   help=f"recurrence modes (default: {' '.join(BENCH_MODES)})")
    b.add_argument("--batch-size", type=int, default=1024, help="windows per step (default: 1024, Table IV)")
    b.add_argument("--repeats", type=int, default=None,
                   help="timed steps per case after 2 warm-up steps (default: 10; 5 with --budget-s)")
    b.add_argument("--budget-s", type=float, default=None,
                   help="wall-clock budget in seconds, counted from the command's start: the shortest length "
                        "runs in every mode, other cases that would overrun it are skipped (default: none)")
    b.add_argument("--multi", type=int, nargs="*", default=None, metavar="K",
                   help=f"also time K models in one step against K single steps "
                        f"(no values: {' '.join(map(str, MULTI_KS))})")
    b.add_argument("--multi-batch-size", type=int, default=None, help="batch of the K-models timing (default: --batch-size)")
    b.add_argument("--no-forward", action="store_true", help="skip timing the forward pass alone")
    b.add_argument("--no-reference", action="store_true",
                   help="skip timing the straightforward port (complex arrays, lambda tiled over batch and "
                        "time, associative_scan) against the auto step at the shortest length")
    b.add_argument("--no-doubling", action="store_true",
                   help="skip timing the lengths that form doubling pairs (L, 2L) once more, alternately, "
                        "for the doubling ratios")
    b.add_argument("--seed", type=SEED, default=0, help="PRNG seed of parameters and random windows (default: 0)")
    b.add_argument("--out", default=None, help="folder for bench.json and the figure (default: bench-<time> in the "
                                               "runs folder, where the Speed page finds it)")
    b.add_argument("--write-table", action="store_true",
                   help="save the fastest mode per length to complexndm_core/mode_table.json ({platform: {L: mode}})")
    b.add_argument("--table-path", default=None, help="where --write-table writes (default: complexndm_core/mode_table.json)")
    b.add_argument("--no-progress", action="store_true", help="print nothing but the final table")

    w = sub.add_parser("sweep", help="the paper's experiments: Table II (ring grid) or Fig. 9 (Q = 0 against 0.1)",
                       description="Train many models together (one step for all) over seeds: 'table2' is the 3 x 4 grid of "
                                   "max phase by magnitude range (test RMSE mean ± std), 'smooth-q' compares Q = 0 "
                                   "and Q = 0.1 (test MSE distributions and their KDE). The default budget fits a "
                                   "2-core CPU; --paper-budget is the paper's (300 epochs, batch 1024, 200k windows).")
    w.add_argument("sweep", choices=list(SWEEPS), help="which experiment")
    w.add_argument("--seeds", type=int, default=None, help="number of seeds (default: "
                   + ", ".join(f"{n} for {k}" for k, n in DEFAULT_SEEDS.items()) + ")")
    w.add_argument("--first-seed", type=SEED, default=0, help="first seed; seeds are consecutive (default: 0)")
    w.add_argument("--data", default="synthetic",
                   help="'synthetic' (the built-in bench) or a Kaggle-format measures_v2.csv (default: synthetic)")
    w.add_argument("--bench-hours", type=positive_float, default=DEFAULT_BENCH_HOURS, help="hours of bench data (default: 20 h)")
    w.add_argument("--bench-seed", type=SEED, default=0, help="seed of the bench's drive cycles (default: 0)")
    w.add_argument("--out", default=None, help="run folder (default: sweep-<sweep>-<time> in the runs folder)")
    budget = w.add_mutually_exclusive_group()
    budget.add_argument("--paper-budget", action="store_true",
                        help="the paper's budget: 300 epochs, batch 1024, 200k windows, peak lr 2e-4 (for a GPU)")
    budget.add_argument("--tiny", action="store_true", help="a seconds-long smoke run (tiny model, 1 epoch)")
    w.add_argument("--regime", choices=list(REGIME_HELP), default="learn",
                   help="what the eigenvalues may do (default: learn): "
                        + "; ".join(f"{k}: {v}" for k, v in REGIME_HELP.items()))
    chunks = ", ".join(f"{n} for {k}" for k, n in DEFAULT_CHUNKS.items())
    w.add_argument("--chunk", type=int, default=None, help=f"models per step (default: {chunks})")
    w.add_argument("--order", choices=["per_model", "shared"], default="per_model",
                   help="batch order: each model its own seed's (as separate runs) or all the first's (default: per_model)")
    w.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_process_flags(w)
    add_config_flags(w)


def add_process_flags(p: argparse.ArgumentParser) -> None:
    """JAX's multi-process start (complexndm_core.distributed): every process runs the same command."""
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


def format_metrics(m: dict) -> str:
    """The per-target table of Table III: RMSE (K), MSE (K^2), l_inf (K), and beside it the RMSE of
    the baselines on the same windows (when ``m`` has ``baselines``) and the skill."""
    base = m.get("baselines") or {}
    rows = [("target", "RMSE (K)", "MSE (K^2)", "l_inf (K)", *(f"{b} RMSE (K)" for b in base))]
    for name, v in m["per_target"].items():
        rows.append((name, f"{v['rmse_K']:.3f}", f"{v['mse_K2']:.3f}", f"{v['linf_K']:.3f}",
                     *(f"{b['per_target'][name]['rmse_K']:.3f}" for b in base.values())))
    rows.append(("all", f"{m['test_rmse_K']:.3f}", f"{m['test_mse_K2']:.3f}", f"{m['test_linf_K']:.3f}",
                 *(f"{b['test_rmse_K']:.3f}" for b in base.values())))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    text = "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)
    if base:
        text += "\n" + format_skill(m)
    if m.get("by_step"):
        text += "\n" + format_by_step(m["by_step"])
    return text


def format_by_step(block: dict) -> str:
    """The RMSE (K) at a few steps k inside the window (``horizon.by_step_block``): one row per
    estimator and target, one column per k."""
    ks = block["k"]
    rows = [("RMSE (K) at step k", "", *(f"k={k}" for k in ks))]
    for name, per_target in block["rmse_K"].items():
        rows += [(name, t, *(f"{v:.3f}" for v in vals)) for t, vals in per_target.items()]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)


def format_skill(m: dict) -> str:
    """One line: the skill against persistence and how the model stands against each baseline."""
    parts = [f"skill {m['skill']:.2f} (1 - RMSE / persistence RMSE; 0 = persistence, 1 = perfect)"]
    for name, b in m["baselines"].items():
        parts.append(f"{m['test_rmse_K'] / b['test_rmse_K']:.2f}x {name}")
    return "; ".join(parts)


def cmd_train(args, signals: Signals) -> int:
    import warnings

    from complexndm_core import recipe, runs
    from complexndm_core.distributed import is_writer
    from complexndm_core.experiment import cached_frame, data_info_for, prepare_data
    from complexndm_core.train import train

    config = config_from_args(args)
    if args.rerun is not None:                  # a bad target fails before the data load, not after
        from complexndm_core.rerun_live import check_target

        check_target(args.rerun)
    user_set = {k[4:] for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    out = Path(args.out) if args.out else runs.runs_root() / runs.new_run_name()
    writer = is_writer()               # process 0 alone writes the run folder
    signals.check("before the run started")
    created = not out.exists()
    if writer:
        runs.claim_run(out, overwrite=args.overwrite)
    try:
        info = data_info_for(args.data, args.bench_seed, args.bench_hours)
        print(f"loading data: {info['source']}", file=sys.stderr)
        t0 = time.perf_counter()
        with warnings.catch_warnings():     # Dataset.warnings says each once, below
            warnings.simplefilter("ignore")
            dataset = prepare_data(config, info, frame=cached_frame(info, runs.data_cache_dir()))
        info = {**info, "load_s": time.perf_counter() - t0}      # data.json: what the app's estimates read
        for w in dataset.warnings:
            print(f"warning: {w}", file=sys.stderr)
        print(f"profiles: test {_used(dataset.test)}; validation {_used(dataset.val)}; "
              f"training {len(dataset.train.profile_slices)} profile(s)", file=sys.stderr)
        signals.check("while loading the data, before the first training step")
        plan = recipe.plan(config, dataset.train.num_windows, args.recipe, user_set)
        print(plan.describe(), file=sys.stderr, flush=True)
        timer = recipe.StepTimer(lambda ms: print(plan.describe(ms), file=sys.stderr, flush=True),
                                 after=plan.whole_window_start())
        callbacks = [StopOnSignal(signals), timer]
        live = _live_rerun(args.rerun, plan.config, dataset) if args.rerun is not None else None
        if live is not None:
            callbacks.append(live)
        try:
            result = train(plan.config, dataset, run_dir=out if writer else None, data_info=info,
                           progress=writer and not args.no_progress, callbacks=callbacks)
        finally:
            if live is not None:
                live.flush()
                live.rec.flush(timeout_sec=10.0)
                live.rec.disconnect()
    except Interrupted as e:
        if writer:
            _mark_stopped(runs.Run(out), "interrupted", str(e))
        raise
    except BaseException:
        if writer:
            runs.release_run(out)
            if created and not any(out.iterdir()):
                out.rmdir()              # bad data, say: leave no empty folder behind
        raise
    stop = None
    signum = signals.agreed()
    if signum is not None:
        step = result.summary["steps"]
        where = (f"at step {step} of {plan.total_steps}" if result.summary["stopped"] else "during the final evaluation (which completed)")
        stop = Interrupted(signum, where, verb="stopped" if step else "interrupted")
        if writer:
            _mark_stopped(runs.Run(out), "stopped" if step else "interrupted", str(stop))
    if writer and stop is None:
        _save_anatomy(out)
    if writer:
        runs.release_run(out)
    s = result.summary
    print(f"run: {out}" if writer else "run: written by process 0")
    print(f"device: {s['device']}  mode: {s['mode']}  params: {s['n_params']}  steps: {s['steps']}  "
          f"step: {s['step_ms']:.1f} ms  compile: {s['compile_s']:.1f} s  wall: {s['wall_s']:.1f} s")
    print(format_metrics(s))
    if stop is not None:
        raise stop
    return 0


def _save_anatomy(out: Path) -> None:
    """The run's anatomy saved beside its summary (``anatomy.after_training``); a failure is a warning."""
    from complexndm_core.anatomy import after_training, anatomy_file
    from complexndm_core.data import one_line

    t0 = time.perf_counter()
    try:
        after_training(out)
    except (ValueError, OSError) as e:
        print(f"warning: where the run errs was not saved ({one_line(e)})", file=sys.stderr)
    else:
        print(f"anatomy: {anatomy_file('best')} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)


def _live_rerun(target: str, config, dataset):
    """The live Rerun logger of ``train --rerun`` (complexndm_core.rerun_live), its sink attached."""
    from complexndm_core import rerun_live

    window = rerun_live.validation_window(dataset.val, config)
    rec, where, _ = rerun_live.open_live_stream(target)
    print(f"rerun: training live to {where} (validation window of profile {window.profile_id})", file=sys.stderr)
    return rerun_live.LiveTrainingLogger(rec, config, window, dataset.scales)


def _used(split) -> str:
    return ", ".join(map(str, split.profile_slices)) or "none"


def _mark_stopped(run, state: str, message: str) -> None:
    """Write the run's final ``state`` and a true message (it names last.npz and summary.json only
    when they exist); keeps the other fields of status.json, releases the run's lock."""
    from complexndm_core import runs

    kept = [f"the last good parameters are in {run.file('last.npz')}"] if run.file("last.npz").exists() else \
        ["no trained parameters were saved"]
    if run.file("summary.json").exists():
        kept.append("test metrics in summary.json")
    try:
        old = runs.read_json(run.file("status.json"))
    except runs.CheckpointError:
        old = {}
    old = old if isinstance(old, dict) else {}
    runs.write_json(run.file("status.json"), {**old, "state": state, "message": f"{message}; {'; '.join(kept)}",
                                              "time": time.time(), "pid": os.getpid()})
    runs.release_run(run.path)


def cmd_evaluate(args, signals: Signals) -> int:
    from complexndm_core.experiment import evaluate_run
    from complexndm_core.runs import Run

    Run(args.run).check()              # every run file, so that a malformed one is one line here
    m = evaluate_run(args.run, which=args.which, source=args.data)
    bad = [k for k in ("test_rmse_K", "test_mse_K2", "test_linf_K") if not math.isfinite(m[k])]
    if bad:
        raise EvaluationError(f"the {args.which} parameters of {args.run} give non-finite test metrics "
                              f"({', '.join(bad)}): the model diverges on this data")
    print(format_metrics(m))
    return 0


def cmd_diagnose(args, signals: Signals) -> int:
    import json

    from complexndm_core.anatomy import cached_run_anatomy, default_steps, text_report
    from complexndm_core.experiment import cached_frame
    from complexndm_core.runs import Run, data_cache_dir

    run = Run(args.run)
    run.check()
    info = run.data_info()
    a = cached_run_anatomy(run, args.which, frame=lambda: cached_frame(info, data_cache_dir()), n_bins=args.bins,
                           n_worst=args.worst)
    ks = args.k or default_steps(run.config().estimation_length)
    print(json.dumps(a.to_dict(ks)) if args.json else text_report(a, ks))
    return 0


class EvaluationError(RuntimeError):
    """The saved parameters give NaN or infinite metrics."""


def cmd_synth(args, signals: Signals) -> int:
    from complexndm_core.pmsm_bench import simulate_bench
    from complexndm_core.runs import atomic_write_bytes

    df = simulate_bench(seed=args.seed, hours=args.hours, profiles=args.profiles)
    atomic_write_bytes(Path(args.out), df.to_csv(index=False).encode())
    print(f"wrote {len(df)} rows ({df.profile_id.nunique()} profiles) to {args.out}")
    return 0


def cmd_rerun(args, signals: Signals) -> int:
    import numpy as np

    if (args.save is None) == (args.connect is None):
        raise ValueError("give exactly one of --save PATH and --connect URL")
    fresh = args.run == "fresh"
    if fresh and args.training:
        raise ValueError("--training needs a run folder: a fresh model has no training log")
    from complexndm_core import rerun_content, rerun_serve

    if not fresh:
        from complexndm_core.runs import Run

        Run(args.run).check()
    if args.connect is not None:
        rerun_serve.check_viewer_url(args.connect, reachable=True)   # fail before the model runs, not after
    t0 = time.perf_counter()
    bench = {"source": "synthetic", "bench_seed": args.bench_seed, "bench_hours": args.bench_hours}
    inputs = rerun_content.profile_recording_inputs(None if fresh else args.run, args.profile, which=args.which,
                                         seed=args.seed, bench=bench, training=args.training)
    content = inputs.build(training=args.training, inputs=args.inputs)
    t1 = time.perf_counter()
    if args.save is not None:
        rerun_serve.save_rrd(content, args.save)
        where = args.save
    else:
        rerun_serve.send_to_viewer(content, args.connect)
        where = args.connect
    est = content.estimate.states
    n_est = int((~np.isnan(est.real).any(axis=1)).sum())
    print(f"{'wrote' if args.save else 'sent'} {content.name}: {n_est} of {len(est)} steps, "
          f"{est.shape[1]} states{', training log' if args.training else ''} -> {where} "
          f"(model {t1 - t0:.1f} s, rerun {time.perf_counter() - t1:.2f} s)")
    return 0


def cmd_bench(args, signals: Signals) -> int:
    from complexndm_core import benchmark as bm
    from complexndm_core.runs import new_run_name, runs_root

    if args.budget_s is not None and not (math.isfinite(args.budget_s) and args.budget_s > 0):
        raise ValueError(f"--budget-s must be > 0 (got {args.budget_s})")
    if args.repeats is not None and args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1 (got {args.repeats})")
    for name, v in (("--batch-size", args.batch_size), ("--multi-batch-size", args.multi_batch_size)):
        if v is not None and v < 1:
            raise ValueError(f"{name} must be >= 1 (got {v})")
    if any(length < 1 for length in args.lengths):
        raise ValueError(f"--lengths must be positive (got {' '.join(map(str, args.lengths))})")
    if args.multi is not None and any(k < 1 for k in args.multi):
        raise ValueError(f"--multi values must be >= 1 (got {' '.join(map(str, args.multi))})")
    def say(msg: str) -> None:                    # called before every case: the safe point of a signal
        signals.check("during the benchmark; nothing was written")
        if not args.no_progress:
            print(msg, file=sys.stderr, flush=True)

    out = args.out or str(runs_root() / new_run_name("bench-"))
    multi = None if args.multi is None else (args.multi or list(bm.MULTI_KS))
    res = bm.run_bench(args.lengths, args.modes, batch_size=args.batch_size, repeats=args.repeats,
                       budget_s=args.budget_s, seed=args.seed, forward=not args.no_forward, multi_ks=multi or (),
                       multi_batch_size=args.multi_batch_size,
                       reference=not args.no_reference, doubling=not args.no_doubling, progress=say,
                       started=STARTED)
    from complexndm_core.bench_figure import speed_figure  # Plotly loads only for bench

    paths = bm.write_results(res, out, figure=speed_figure(res))
    print(f"device: {res['device']['name']} ({res['device']['platform']})  batch: {res['batch_size']}  "
          f"repeats: {res['repeats']}  wall: {res['wall_s']:.0f} s")
    print(bm.format_table(res))
    print("targets: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                  for k, v in res["targets"].items()))
    if args.write_table:
        table_path = Path(args.table_path) if args.table_path else Path(bm.__file__).with_name("mode_table.json")
        bm.write_mode_table(bm.best_mode_table(res), table_path)
        print(f"mode table: {table_path}")
    print(f"wrote {paths['json']}, {paths['html']}")
    return 0


def cmd_sweep(args, signals: Signals) -> int:
    import shutil
    import tempfile

    from complexndm_core import sweeps
    from complexndm_core.distributed import is_writer
    from complexndm_core.experiment import data_info_for, prepare_data
    from complexndm_core.runs import new_run_name, runs_root

    kind = sweeps.sweep_kind(args.sweep)
    for name in kind.varied:
        if getattr(args, f"cfg_{name}") is not None:
            raise ValueError(f"--{name.replace('_', '-')} is set by the {args.sweep} sweep itself")
    budget = "paper" if args.paper_budget else "tiny" if args.tiny else "default"
    changes = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    seeds = sweeps.seed_list(args.seeds if args.seeds is not None else kind.seeds, args.first_seed)
    if args.chunk is not None and args.chunk < 1:        # before any output (run_sweep checks it too)
        raise ValueError(f"--chunk must be a positive integer (got {args.chunk})")
    out = args.out or str(runs_root() / new_run_name(f"sweep-{args.sweep}-{args.regime}-"))
    info = data_info_for(args.data, args.bench_seed, args.bench_hours)
    print(f"loading data: {info['source']}", file=sys.stderr)
    dataset = prepare_data(sweeps.data_config(budget, **changes), info)
    plan = sweeps.budget_plan(budget, int(dataset.train.num_windows), args.regime, **changes)
    base = plan.config
    print(plan.describe(), file=sys.stderr)
    writer = is_writer()               # process 0 alone writes the run folder; the others a scratch one
    folder = out if writer else tempfile.mkdtemp(prefix="complexndm-sweep-")
    try:
        res = sweeps.run_sweep(args.sweep, base, seeds, info, out=folder, chunk=args.chunk, order=args.order,
                               progress=writer and not args.no_progress, budget=budget, regime=args.regime,
                               dataset=dataset, should_stop=lambda: signals.agreed() is not None)
    finally:
        if not writer:
            shutil.rmtree(folder, ignore_errors=True)
    signals.check(f"during the sweep; {len(res['models'])} of {res['n_models']} models finished and are "
                  f"kept in {out}")
    print(f"run: {out}" if writer else "run: written by process 0")
    print(f"device: {res['device']['name']}  budget: {budget}  regime: {args.regime}  models: {res['n_models']}  "
          f"epochs: {base.epochs}  batch: {base.batch_size}  L: {base.estimation_length}")
    print(sweeps.format_summary(res))
    return 0


def cmd_whatif(args, signals: Signals) -> int:
    from complexndm_core import whatif as wi
    from complexndm_core.runs import Run

    unknown = [name for name, _ in args.limit if name not in wi.TARGET_COLS]
    if unknown:
        raise ValueError(f"--limit names {', '.join(map(repr, unknown))}, not one of {', '.join(wi.TARGET_COLS)}")
    Run(args.run).check()
    cycle = wi.read_cycle(args.cycle)
    result = wi.run_whatif(args.run, cycle, args.start, which=args.which, anchor=args.anchor)
    if args.out is not None:
        wi.write_estimates(args.out, result)
    print(f"cycle: {cycle.kind}, {cycle.hours:.2f} h, {len(result.time_s)} steps of {result.dt_s:g} s; start "
          + ", ".join(f"{t} {v:.1f} °C" for t, v in zip(wi.TARGET_COLS, result.start_c)))
    for w in result.warnings:
        print(f"warning: {w.sentence()}")
    for line in wi.limit_readout(result, dict(args.limit)):
        print(line)
    rows = wi.error_rows(result)
    if rows is None:
        print("no bench truth: the run was not trained on the bench")
    else:
        print("RMSE (K) against the bench's truth:")
        for r in rows:
            print(f"  {r['target']:<15}" + "  ".join(f"{k.removesuffix(' RMSE (K)')} {v:6.2f}"
                                                    for k, v in r.items() if k != "target"))
    if args.out is not None:
        print(f"wrote {len(result.time_s)} rows to {args.out}")
    return 0


def app_command(host: str | None, port: int, compile_cache: bool = True) -> tuple[list[str], dict[str, str], str | None]:
    """``(argv, environment additions, warning)`` of ``complexndm app``: Streamlit on the explorer's
    entry file with :data:`APP_OPTIONS` as flags, on ``host`` (default 127.0.0.1); without
    ``compile_cache`` the app compiles every program afresh (``runs.NO_CACHE_ENV``)."""
    import explorer
    from complexndm_core.runs import NO_CACHE_ENV

    options = {**APP_OPTIONS, "server.port": port}
    env, warning = ({} if compile_cache else {NO_CACHE_ENV: "1"}), None
    if host is not None:
        options["server.address"] = host
        env[HOST_ENV] = host
        if not is_loopback(host):
            warning = (f"complexndm: warning: serving on {host}, not 127.0.0.1: anyone who can reach this "
                       "machine can read server paths and start training jobs")
    flags = [f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in options.items()]
    app = Path(explorer.__file__).resolve().parent / "app.py"
    return [sys.executable, "-m", "streamlit", "run", str(app), *flags], env, warning


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only: ``localhost`` or a loopback IP."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_app(args, signals: Signals) -> int:
    argv, env, warning = app_command(args.host, args.port, compile_cache=not args.no_compile_cache)
    if warning:
        print(warning, file=sys.stderr)
    signals.check("before the app started")
    signals.restore()
    os.execve(argv[0], argv, {**os.environ, **env})   # Streamlit takes this process (and its signals)


COMMANDS = {"train": cmd_train, "evaluate": cmd_evaluate, "diagnose": cmd_diagnose, "synth": cmd_synth, "rerun": cmd_rerun,
            "bench": cmd_bench, "sweep": cmd_sweep, "whatif": cmd_whatif, "app": cmd_app}


def main(argv=None) -> int:
    """Run one subcommand; returns its exit code (0, 1: failed, 2: bad input, 130/143: signal)."""
    import warnings

    signals = Signals()
    signals.install()                  # first, so that a signal while JAX starts is recorded too
    formatwarning, warnings.formatwarning = warnings.formatwarning, _one_line_warning   # one line, no source
    try:
        return _run(argv, signals)
    finally:
        signals.restore()
        warnings.formatwarning = formatwarning


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"warning: {message}\n"


def _run(argv, signals: Signals) -> int:
    args = build_parser().parse_args(argv)
    from complexndm_core.sharding import use_compile_cache, use_cpu_cores

    use_cpu_cores()   # one JAX device per CPU core (JAX_NUM_CPU_DEVICES=1 keeps one)
    if args.command != "app":         # the app's own process does it (app.py), told by the environment
        use_compile_cache(not args.no_compile_cache)
    joined = []
    code = _command(args, signals, joined)
    if joined:
        _leave(code)
    return code


def _command(args, signals: Signals, joined: list) -> int:
    """Run ``args.command``; every error it can meet becomes one line and an exit code."""
    from complexndm_core.data import DataError
    from complexndm_core.runs import CheckpointError, RunFolderError

    try:
        if args.command in MULTI_PROCESS_COMMANDS and _join(args, signals):
            joined.append(True)
        signals.check("before the command started")
        code = COMMANDS[args.command](args, signals)
        signals.check("while the command ran")
        return code
    except Interrupted as e:
        print(f"complexndm: {e}", file=sys.stderr)
        return 128 + e.signum
    except BrokenPipeError:            # the reader of stdout went away (`| head`): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except (DataError, CheckpointError, RunFolderError, ValueError, OSError) as e:
        print(f"complexndm: error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # TrainingError, EvaluationError, distributed.ProcessLost and friends
        print(f"complexndm: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:     # a bug: one line still, with its type
        print(f"complexndm: internal error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1


def _join(args, signals: Signals) -> bool:
    """Join a multi-process run where the flags or the environment ask for one (before JAX's first
    computation); from then on a signal to any process stops them all (:meth:`Signals.agreed`)."""
    import jax

    from complexndm_core import distributed

    cluster = distributed.cluster_from(args.coordinator, args.num_processes, args.process_id, args.cluster,
                                       args.dist_timeout)
    if not distributed.start(cluster):
        return False
    signals.install()                  # again: JAX's preemption notifier took SIGTERM for itself
    signals.collective = distributed.agree_max
    print(f"process {jax.process_index()} of {jax.process_count()}: {jax.local_device_count()} of "
          f"{jax.device_count()} devices here", file=sys.stderr, flush=True)
    return True


def _leave(code: int) -> None:
    """End this process's part of a multi-process run. A normal end or an agreed stop (signal) waits
    for the others at JAX's shutdown barrier; an error exits at once, so that the others' next
    collective fails at once (and they end with one sentence) instead of waiting for a timeout."""
    from complexndm_core import distributed

    if code == 0 or code in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        distributed.shutdown()
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
