"""The ``complexndm`` command line: train, evaluate, synth (and more subcommands as they are added).

Every error a user can cause (bad flags, bad data, a corrupt run) ends with exit code 2 and one
line on stderr; a run whose loss turns NaN ends with exit code 1 and one line.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
import typing

from complexndm_core.config import Config, field_help
from complexndm_core.recurrence import MODES

UNITS = {"max_phase": "rad", "sample_period_s": "s", "init_lr": "", "peak_lr": "", "end_lr": ""}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _field_type(f: dataclasses.Field):
    hint = typing.get_type_hints(Config)[f.name]
    origin = typing.get_origin(hint)
    if origin is tuple:
        return int, "+"
    return hint, None


def add_config_flags(p: argparse.ArgumentParser) -> None:
    """One flag per Config field, its default and unit in the help."""
    helps = field_help()
    g = p.add_argument_group("model and training (defaults: the paper's Table IV)")
    for f in dataclasses.fields(Config):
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


def config_from_args(args) -> Config:
    changes = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    return Config(**changes)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="complexndm", description="complexNDM: train, evaluate and inspect complex neural "
                                               "dynamics models of PMSM temperatures.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("train", help="train a model and write a run folder",
                       description="Train a complexNDM on the built-in PMSM bench or a Kaggle-format CSV.")
    t.add_argument("--data", default="synthetic",
                   help="'synthetic' (the built-in PMSM thermal bench) or the path of a Kaggle-format "
                        "measures_v2.csv (default: synthetic)")
    t.add_argument("--bench-hours", type=float, default=20.0,
                   help="hours of 2 Hz bench data to simulate when --data is synthetic (default: 20 h)")
    t.add_argument("--bench-seed", type=int, default=0, help="seed of the bench's drive cycles (default: 0)")
    t.add_argument("--out", default=None, help="run folder to write (default: runs/<timestamp>)")
    t.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_config_flags(t)

    e = sub.add_parser("evaluate", help="test metrics of a saved run, per target (as Table III)")
    e.add_argument("run", help="run folder")
    e.add_argument("--which", choices=["best", "last"], default="best", help="parameters to use (default: best)")
    e.add_argument("--data", default=None, help="evaluate on this CSV instead of the run's own data")

    s = sub.add_parser("synth", help="write the built-in PMSM bench data as a Kaggle-format CSV")
    s.add_argument("--out", required=True, help="CSV file to write")
    s.add_argument("--hours", type=float, default=20.0, help="hours of 2 Hz data (default: 20 h)")
    s.add_argument("--seed", type=int, default=0, help="seed of the drive cycles (default: 0)")

    r = sub.add_parser("rerun", help="stream a model's hidden states over a profile to Rerun (.rrd file or a viewer)",
                       description="Log a model's hidden-state trajectories (complex plane, Re/Im/|x|), its "
                                   "temperature estimates against the measurements and the inputs over one "
                                   "profile to Rerun: an .rrd file (--save) or a running viewer (--connect).")
    r.add_argument("run", help="run folder, or the word 'fresh' for a freshly initialised model "
                               "(write ./fresh for a folder of that name)")
    r.add_argument("--profile", type=int, default=65, help="profile id (default: 65, a test profile)")
    r.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters of the run to use (default: best)")
    r.add_argument("--seed", type=int, default=0, help="PRNG seed of a fresh model's initialisation (default: 0)")
    r.add_argument("--bench-hours", type=float, default=20.0,
                   help="hours of bench data a fresh model is run on (default: 20 h)")
    r.add_argument("--bench-seed", type=int, default=0, help="seed of a fresh model's bench data (default: 0)")
    r.add_argument("--save", metavar="PATH", default=None, help="write the recording to this .rrd file")
    r.add_argument("--connect", metavar="URL", default=None,
                   help="send the recording to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    r.add_argument("--training", action="store_true",
                   help="include the run's training log (losses, learning rate, eigenvalues; timeline train_step)")
    r.add_argument("--inputs", choices=["normalised", "physical"], default="normalised",
                   help="units of the logged inputs (default: normalised)")
    add_bench_sweep_parsers(sub)
    return p


def add_bench_sweep_parsers(sub) -> None:
    """The ``bench`` and ``sweep`` subcommands (complexndm_core.benchmark, complexndm_core.sweeps)."""
    from complexndm_core.benchmark import BENCH_MODES, LENGTHS, MULTI_KS
    from complexndm_core.sweeps import SWEEPS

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
                   help="wall-clock budget in seconds: cases that would overrun it are skipped (default: none)")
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
    b.add_argument("--seed", type=int, default=0, help="PRNG seed of parameters and random windows (default: 0)")
    b.add_argument("--out", default="results/bench", help="folder for bench.json and the figure (default: results/bench)")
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
    w.add_argument("--seeds", type=int, default=None, help="number of seeds (default: 5 for table2, 16 for smooth-q)")
    w.add_argument("--first-seed", type=int, default=0, help="first seed; seeds are consecutive (default: 0)")
    w.add_argument("--data", default="synthetic",
                   help="'synthetic' (the built-in bench) or a Kaggle-format measures_v2.csv (default: synthetic)")
    w.add_argument("--bench-hours", type=float, default=20.0, help="hours of bench data (default: 20 h)")
    w.add_argument("--bench-seed", type=int, default=0, help="seed of the bench's drive cycles (default: 0)")
    w.add_argument("--out", default=None, help="run folder (default: runs/sweep-<sweep>-<time>)")
    budget = w.add_mutually_exclusive_group()
    budget.add_argument("--paper-budget", action="store_true",
                        help="the paper's budget: 300 epochs, batch 1024, 200k windows, peak lr 2e-4 (for a GPU)")
    budget.add_argument("--tiny", action="store_true", help="a seconds-long smoke run (tiny model, 1 epoch)")
    w.add_argument("--chunk", type=int, default=None, help="models per step (default: 12 for table2, 16 for smooth-q)")
    w.add_argument("--order", choices=["per_model", "shared"], default="per_model",
                   help="batch order: each model its own seed's (as separate runs) or all the first's (default: per_model)")
    w.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_config_flags(w)


def format_metrics(m: dict) -> str:
    """The per-target table of Table III: RMSE (K), MSE (K^2), l_inf (K)."""
    rows = [("target", "RMSE (K)", "MSE (K^2)", "l_inf (K)")]
    for name, v in m["per_target"].items():
        rows.append((name, f"{v['rmse_K']:.3f}", f"{v['mse_K2']:.3f}", f"{v['linf_K']:.3f}"))
    rows.append(("all", f"{m['test_rmse_K']:.3f}", f"{m['test_mse_K2']:.3f}", f"{m['test_linf_K']:.3f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)


def cmd_train(args) -> int:
    import time

    from complexndm_core.experiment import data_info_for, prepare_data
    from complexndm_core.train import train

    config = config_from_args(args)
    if not (math.isfinite(args.bench_hours) and args.bench_hours > 0):
        raise ValueError(f"--bench-hours must be > 0 (got {args.bench_hours})")
    out = args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}"
    info = data_info_for(args.data, args.bench_seed, args.bench_hours)
    print(f"loading data: {info['source']}", file=sys.stderr)
    dataset = prepare_data(config, info)
    for w in dataset.warnings:
        print(f"warning: {w}", file=sys.stderr)
    result = train(config, dataset, run_dir=out, data_info=info, progress=not args.no_progress)
    s = result.summary
    print(f"run: {out}")
    print(f"device: {s['device']}  mode: {s['mode']}  params: {s['n_params']}  steps: {s['steps']}  "
          f"step: {s['step_ms']:.1f} ms  compile: {s['compile_s']:.1f} s  wall: {s['wall_s']:.1f} s")
    print(format_metrics(s))
    return 0


def cmd_evaluate(args) -> int:
    from complexndm_core.experiment import evaluate_run

    m = evaluate_run(args.run, which=args.which, source=args.data)
    print(format_metrics(m))
    return 0


def cmd_synth(args) -> int:
    from pathlib import Path

    from complexndm_core.pmsm_bench import simulate_bench
    from complexndm_core.runs import atomic_write_bytes

    if not (math.isfinite(args.hours) and args.hours > 0):
        raise ValueError(f"--hours must be > 0 (got {args.hours})")
    df = simulate_bench(seed=args.seed, hours=args.hours)
    atomic_write_bytes(Path(args.out), df.to_csv(index=False).encode())
    print(f"wrote {len(df)} rows ({df.profile_id.nunique()} profiles) to {args.out}")
    return 0


def cmd_rerun(args) -> int:
    import time

    import numpy as np

    if (args.save is None) == (args.connect is None):
        raise ValueError("give exactly one of --save PATH and --connect URL")
    fresh = args.run == "fresh"
    if fresh and args.training:
        raise ValueError("--training needs a run folder: a fresh model has no training log")
    if fresh and not (math.isfinite(args.bench_hours) and args.bench_hours > 0):
        raise ValueError(f"--bench-hours must be > 0 (got {args.bench_hours})")
    from complexndm_core import rerun_stream as rs

    if args.connect is not None:
        rs.check_viewer_url(args.connect, reachable=True)   # fail before the model runs, not after
    t0 = time.perf_counter()
    bench = {"source": "synthetic", "bench_seed": args.bench_seed, "bench_hours": args.bench_hours}
    inputs = rs.profile_recording_inputs(None if fresh else args.run, args.profile, which=args.which,
                                         seed=args.seed, bench=bench, training=args.training)
    content = inputs.build(training=args.training, inputs=args.inputs)
    t1 = time.perf_counter()
    if args.save is not None:
        rs.save_rrd(content, args.save)
        where = args.save
    else:
        rs.send_to_viewer(content, args.connect)
        where = args.connect
    est = content.estimate.states
    n_est = int((~np.isnan(est.real).any(axis=1)).sum())
    print(f"{'wrote' if args.save else 'sent'} {content.name}: {n_est} of {len(est)} steps, "
          f"{est.shape[1]} states{', training log' if args.training else ''} -> {where} "
          f"(model {t1 - t0:.1f} s, rerun {time.perf_counter() - t1:.2f} s)")
    return 0


def cmd_bench(args) -> int:
    from pathlib import Path

    from complexndm_core import benchmark as bm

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
    say = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    multi = None if args.multi is None else (args.multi or list(bm.MULTI_KS))
    res = bm.run_bench(args.lengths, args.modes, batch_size=args.batch_size, repeats=args.repeats,
                       budget_s=args.budget_s, seed=args.seed, forward=not args.no_forward, multi_ks=multi or (),
                       multi_batch_size=args.multi_batch_size,
                       reference=not args.no_reference, doubling=not args.no_doubling, progress=say)
    paths = bm.write_results(res, args.out)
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


def cmd_sweep(args) -> int:
    import time

    from complexndm_core import sweeps
    from complexndm_core.experiment import data_info_for

    varied = {"table2": ("seed", "r_min", "r_max", "max_phase"), "smooth-q": ("seed", "smooth_q")}[args.sweep]
    for name in varied:
        if getattr(args, f"cfg_{name}") is not None:
            raise ValueError(f"--{name.replace('_', '-')} is set by the {args.sweep} sweep itself")
    if not (math.isfinite(args.bench_hours) and args.bench_hours > 0):
        raise ValueError(f"--bench-hours must be > 0 (got {args.bench_hours})")
    budget = "paper" if args.paper_budget else "tiny" if args.tiny else "default"
    changes = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    base = sweeps.budget_config(budget, **changes)
    seeds = sweeps.seed_list(args.seeds if args.seeds is not None else sweeps.DEFAULT_SEEDS[args.sweep],
                             args.first_seed)
    chunk = args.chunk if args.chunk is not None else sweeps.DEFAULT_CHUNKS[args.sweep]
    if chunk < 1:
        raise ValueError(f"--chunk must be a positive integer (got {chunk})")
    out = args.out or f"runs/sweep-{args.sweep}-{time.strftime('%Y%m%d-%H%M%S')}"
    info = data_info_for(args.data, args.bench_seed, args.bench_hours)
    print(f"loading data: {info['source']}", file=sys.stderr)
    res = sweeps.run_sweep(args.sweep, base, seeds, info, out=out, chunk=chunk, order=args.order,
                           progress=not args.no_progress, budget=budget)
    print(f"run: {out}")
    print(f"device: {res['device']['name']}  budget: {budget}  models: {res['n_models']}  "
          f"epochs: {base.epochs}  batch: {base.batch_size}  L: {base.estimation_length}")
    print(sweeps.format_summary(res))
    return 0


COMMANDS = {"train": cmd_train, "evaluate": cmd_evaluate, "synth": cmd_synth, "rerun": cmd_rerun}
COMMANDS.update({"bench": cmd_bench, "sweep": cmd_sweep})


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    from complexndm_core.data import DataError
    from complexndm_core.runs import CheckpointError

    args = build_parser().parse_args(argv)
    from complexndm_core.sharding import use_cpu_cores

    use_cpu_cores()   # one JAX device per CPU core (JAX_NUM_CPU_DEVICES=1 keeps one)
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        return COMMANDS[args.command](args)
    except (DataError, CheckpointError, ValueError, OSError) as e:
        print(f"complexndm: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("complexndm: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as e:  # TrainingError and friends
        print(f"complexndm: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
