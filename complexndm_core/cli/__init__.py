"""The complexndm command line: train, evaluate, diagnose, sweep, export, app, ...

The commands: train, evaluate, synth, diagnose, rerun, whatif, bench, sweep, grid, export and app.

Every error a user can cause (bad flags, bad data, a corrupt run, a busy run folder) ends with exit
code 2 and one line on stderr; a run whose loss turns NaN, or an evaluation that gives non-finite
metrics, ends with exit code 1 and one line. SIGINT and SIGTERM end a command with 130 and 143; the
handlers only record the signal, and the commands stop at their safe points (``cli.signals``).

The package imports no JAX at load time, so that its handlers are in place before JAX starts. Its
modules, one subject each: ``signals`` (the process's start and its signals), ``flags`` (the flags of
``Config`` and the number types), ``train`` (train, evaluate, synth), ``readouts`` (diagnose, rerun,
whatif), ``experiments`` (bench, sweep), ``grid`` and ``app``; this module builds the parser and runs a command.
"""
from __future__ import annotations

import os
import signal
import sys

from complexndm_core.cli import app, experiments, export, grid, readouts, train
from complexndm_core.cli.flags import Parser
from complexndm_core.cli.signals import Interrupted, Signals

# Imports inside functions: this package imports nothing but the standard library at load time (see the
# docstring), and each command loads only what it runs, so --help stays quick.

MULTI_PROCESS_COMMANDS = ("train", "sweep")


def build_parser() -> Parser:
    """The parser of every subcommand; each sets ``func``, the function that runs it."""
    p = Parser(prog="complexndm", description="complexNDM: train, evaluate and inspect complex neural "
                                               "dynamics models of PMSM temperatures.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    train.add_parsers(sub)
    readouts.add_parsers(sub)
    experiments.add_parsers(sub)
    grid.add_parsers(sub)
    export.add_parsers(sub)
    app.add_parsers(sub)
    for command in sub.choices.values():
        command.add_argument("--no-compile-cache", action="store_true",
                             help="compile every program afresh: no persistent JAX compilation cache (default: "
                                  "jax-cache beside the runs folder; $JAX_COMPILATION_CACHE_DIR, when set, wins; "
                                  "$COMPLEXNDM_NO_COMPILE_CACHE=1 turns it off too)")
    return p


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
    from complexndm_core.training.sharding import use_compile_cache, use_cpu_cores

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
    from complexndm_core.common.files import CheckpointError
    from complexndm_core.data.frames import DataError
    from complexndm_core.runs.folder import RunFolderError

    try:
        if args.command in MULTI_PROCESS_COMMANDS and _join(args, signals):
            joined.append(True)
        signals.check("before the command started")
        code = args.func(args, signals)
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

    from complexndm_core.training import distributed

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
    from complexndm_core.training import distributed

    if code == 0 or code in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        distributed.shutdown()
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

