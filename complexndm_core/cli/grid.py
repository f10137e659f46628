"""``complexndm grid``: a grid of priors (chosen Table II cells at chosen ``Q``, over seeds, in one
regime or both) trained into one folder (``complexndm_core.sweeps.grid``); the Train a grid page
starts exactly this command."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from complexndm_core.cli.flags import DEFAULT_BENCH_HOURS, SEED, add_config_flags, positive_float
from complexndm_core.cli.signals import Signals

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.

PRESETS = ("class",)                       # as sweeps.grid.GRID_PRESETS (kept here: no JAX at load time)
VARIED = ("seed", "r_min", "r_max", "max_phase", "smooth_q")   # the fields the grid sets itself


def ring(text: str) -> tuple[float, float]:
    """An argparse type: ``LO:HI``, e.g. ``0.9:1``."""
    lo, colon, hi = text.partition(":")
    try:
        if not colon:
            raise ValueError
        return float(lo), float(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a ring LO:HI, e.g. 0.9:1 (got {text!r})") from None


def add_parsers(sub) -> None:
    """The ``grid`` subcommand."""
    g = sub.add_parser("grid", help="a grid of priors: Table II cells at chosen Q over seeds, in one regime or both",
                       description="Train chosen cells of Table II (phase bound by initial ring) at chosen "
                                   "smoothness weights Q over seeds, in the prior regime, the learn regime or both, "
                                   "many models a step, into one folder: results.json, status.json and every model "
                                   "as a run folder. Each flag left out is the preset's.")
    g.add_argument("--preset", choices=PRESETS, default="class",
                   help="the grid to start from (default: class: Table II's three phases on the rings 0.9:1 and "
                        "0:0.5, Q = 0.1, 3 seeds, both regimes)")
    g.add_argument("--phases", type=positive_float, nargs="+", default=None, metavar="PHI",
                   help="phase bounds in units of pi (Table II's rows: 0.1 0.5 1)")
    g.add_argument("--rings", type=ring, nargs="+", default=None, metavar="LO:HI",
                   help="initial rings [r_min, r_max] (Table II's columns: 0:0.5 0:1 0.5:1 0.9:1)")
    g.add_argument("--qs", type=float, nargs="+", default=None, metavar="Q", help="smoothness weights (Fig. 9: 0 0.1)")
    g.add_argument("--seeds", type=int, default=None, help="seeds 0 .. N-1: each trains every cell once")
    g.add_argument("--regimes", choices=("prior", "learn"), nargs="+", default=None,
                   help="what the eigenvalues may do, in order (see `complexndm sweep --help`)")
    g.add_argument("--budget", choices=("default", "paper", "tiny"), default=None,
                   help="how each model trains (complexndm_core.training.presets.BUDGETS)")
    g.add_argument("--data", default="synthetic",
                   help="'synthetic' (the built-in bench) or a Kaggle-format measures_v2.csv (default: synthetic)")
    g.add_argument("--bench-hours", type=positive_float, default=DEFAULT_BENCH_HOURS,
                   help="hours of bench data (default: 20 h)")
    g.add_argument("--bench-seed", type=SEED, default=0, help="seed of the bench's drive cycles (default: 0)")
    g.add_argument("--out", default=None, help="the grid's folder, new or empty (default: grid-<time> in the runs folder)")
    g.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    g.add_argument("--time-step", type=Path, default=None, metavar="FILE",
                   help="train nothing: compile the first chunk's step on the grid's windows (the grid then "
                        "compiles it from the cache), time it on this machine and write FILE (JSON), from "
                        "which the grid page scales its estimate")
    add_config_flags(g)
    g.set_defaults(func=cmd_grid)


def grid_spec(args):
    """The ``GridSpec`` of the flags: the preset's, with each flag given in its place."""
    from complexndm_core.sweeps.grid import GRID_PRESETS, GridSpec

    for name in VARIED:
        if getattr(args, f"cfg_{name}") is not None:
            raise ValueError(f"--{name.replace('_', '-')} is set by the grid itself")
    spec = GRID_PRESETS[args.preset].to_dict()
    given = {"phases_pi": args.phases, "rings": args.rings, "qs": args.qs, "seeds": args.seeds,
             "regimes": args.regimes, "budget": args.budget}
    spec.update({k: v for k, v in given.items() if v is not None})
    spec["changes"] = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    return GridSpec.from_dict(spec)


def cmd_grid(args, signals: Signals) -> int:
    from complexndm_core import runs
    from complexndm_core.readouts.experiment import data_info_for
    from complexndm_core.sweeps.grid import run_grid

    spec = grid_spec(args)
    if args.time_step is not None:
        from complexndm_core.cli.experiments import time_grid_step
        return time_grid_step(spec, data_info_for(args.data, args.bench_seed, args.bench_hours), args.time_step)
    out = Path(args.out) if args.out else runs.runs_root() / runs.new_run_name("grid-")
    created = not out.exists()
    runs.claim_run(out)
    try:
        info = data_info_for(args.data, args.bench_seed, args.bench_hours)
        print(f"loading data: {info['source']}; {spec.n_models} models in {len(spec.chunks())} chunks",
              file=sys.stderr, flush=True)
        signals.check("before the grid started")
        res = run_grid(out, spec, info, should_stop=lambda: signals.agreed() is not None,
                       progress=not args.no_progress)
    except BaseException:
        runs.release_run(out)
        if created and out.exists() and not any(out.iterdir()):
            out.rmdir()                  # stopped or refused before it began: no empty folder
        raise
    runs.release_run(out)
    signals.check(f"during the grid; {len(res['models'])} of {res['n_models']} models finished and are kept in {out}")
    print(f"grid: {out}")
    print(f"{len(res['models'])} models in {len(res['chunks'])} chunks, wall {res['wall_s']:.0f} s")
    return 0
