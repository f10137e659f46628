"""``complexndm bench`` and ``sweep``: the training step's speed (Fig. 10) and the paper's experiments
(Table II, Fig. 9) as many models trained together."""
from __future__ import annotations

import math
import sys
from pathlib import Path

from complexndm_core.cli.flags import DEFAULT_BENCH_HOURS, SEED, add_config_flags, add_process_flags, positive_float
from complexndm_core.cli.signals import STARTED, Signals

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.

CALLS = {"readme": "the README's example, train --epochs 3 --num-samples 20000",
         "defaults": "the CLI's defaults, train", "paper-batch": "train --batch-size 1024 (Table IV's batch)",
         "sweep-chunk": "the first chunk of sweep table2 --regime learn (32 models)"}
CALL_FIELDS = {"readme": {"epochs": 3, "num_samples": 20_000}, "defaults": {}, "paper-batch": {"batch_size": 1024}}


def add_parsers(sub) -> None:
    """The ``bench`` and ``sweep`` subcommands (complexndm_core.speed.benchmark, complexndm_core.sweeps)."""
    _add_bench(sub)
    _add_sweep(sub)


def _add_bench(sub) -> None:
    from complexndm_core.speed.benchmark import BENCH_MODES, LENGTHS, MULTI_KS, TABLE_BATCHES, TABLE_LENGTHS

    b = sub.add_parser("bench", help="time the training step of every recurrence mode against estimation length",
                       description="Time one full training step (median after compilation), its compile time, "
                                   "the forward pass and the memory of every recurrence mode at Table IV's shape, "
                                   "on whatever device JAX sees, against the device's matmul rate (Fig. 10).")
    b.add_argument("--lengths", type=int, nargs="+", default=None,
                   help=f"estimation lengths (default: {' '.join(map(str, LENGTHS))}; with --write-table "
                        f"{' '.join(map(str, TABLE_LENGTHS))})")
    b.add_argument("--modes", nargs="+", choices=list(BENCH_MODES), default=list(BENCH_MODES),
                   help=f"recurrence modes (default: {' '.join(BENCH_MODES)})")
    b.add_argument("--batch-size", type=int, nargs="+", default=None,
                   help=f"windows per step, one benchmark for each (default: 1024, Table IV; with --write-table "
                        f"{' '.join(map(str, TABLE_BATCHES))}); with several, each writes <out>-b<batch>")
    b.add_argument("--repeats", type=int, default=None,
                   help="timed steps per case after 2 warm-up steps (default: 10; 5 with --budget-s)")
    b.add_argument("--budget-s", type=float, default=None,
                   help="wall-clock budget in seconds, counted from the command's start, compiles included: "
                        "the first case (the mode auto picks at the shortest length) always runs, every other "
                        "case that would overrun it is skipped and named (default: none)")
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
                   help="save the fastest mode and every mode's step time per length and batch to "
                        "complexndm_core/model/mode_table.json, where mode auto and the time estimates read them")
    b.add_argument("--table-path", default=None, help="where --write-table writes (default: complexndm_core/model/mode_table.json)")
    b.add_argument("--calls", nargs="+", choices=list(CALLS), default=None,
                   help="time whole training calls instead, on the bench as the command line builds them: "
                        + "; ".join(f"{k}: {v}" for k, v in CALLS.items())
                        + " (with --write-table, the README example's loading and evaluation go into the table)")
    b.add_argument("--no-progress", action="store_true", help="print nothing but the final table")
    b.set_defaults(func=cmd_bench)


def _add_sweep(sub) -> None:
    from complexndm_core.sweeps import DEFAULT_CHUNKS, DEFAULT_SEEDS, REGIME_HELP, SWEEPS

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
    w.set_defaults(func=cmd_sweep)




def _bench_args(args, bm) -> tuple[list[int], list[int]]:
    """``(lengths, batches)`` of ``complexndm bench``, checked; ``ValueError`` with one sentence."""
    lengths = args.lengths or list(bm.TABLE_LENGTHS if args.write_table else bm.LENGTHS)
    batches = args.batch_size or list(bm.TABLE_BATCHES if args.write_table else (1024,))
    if args.budget_s is not None and not (math.isfinite(args.budget_s) and args.budget_s > 0):
        raise ValueError(f"--budget-s must be > 0 (got {args.budget_s})")
    if args.repeats is not None and args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1 (got {args.repeats})")
    for name, v in (("--multi-batch-size", args.multi_batch_size),):
        if v is not None and v < 1:
            raise ValueError(f"{name} must be >= 1 (got {v})")
    if any(b < 1 for b in batches):
        raise ValueError(f"--batch-size must be >= 1 (got {' '.join(map(str, batches))})")
    if any(length < 1 for length in lengths):
        raise ValueError(f"--lengths must be positive (got {' '.join(map(str, lengths))})")
    if args.multi is not None and any(k < 1 for k in args.multi):
        raise ValueError(f"--multi values must be >= 1 (got {' '.join(map(str, args.multi))})")
    return lengths, batches


def _call_configs(name: str, info: dict, frame):
    """``(configs, dataset)`` of a timed call (:data:`CALLS`) as the command line builds them."""
    from complexndm_core import sweeps
    from complexndm_core.model.config import Config
    from complexndm_core.readouts.experiment import prepare_data
    from complexndm_core.training import recipe

    if name == "sweep-chunk":
        dataset = prepare_data(sweeps.data_config("default"), info, frame=frame)
        base = sweeps.budget_plan("default", int(dataset.train.num_windows), "learn").config
        items = sweeps.TABLE2.configs(base, sweeps.seed_list(sweeps.TABLE2.seeds, 0))
        return [c for c, _ in items][:sweeps.TABLE2.chunk], dataset
    fields = CALL_FIELDS[name]
    config = Config().replace(**fields)
    dataset = prepare_data(config, info, frame=frame)
    return [recipe.plan(config, int(dataset.train.num_windows), "learn", user_set=fields).config], dataset


def _bench_calls(args, out: str, say) -> int:
    """``complexndm bench --calls``: each call timed, printed and written to ``<out>/calls.json``."""
    import time

    from complexndm_core import runs
    from complexndm_core.common.files import write_json
    from complexndm_core.model.recurrence import TABLE_FILE
    from complexndm_core.readouts.experiment import cached_frame, data_info_for
    from complexndm_core.speed import benchmark as bm
    from complexndm_core.speed.calls import time_training_call

    info = data_info_for("synthetic")
    t0 = time.perf_counter()
    start_s = t0 - STARTED                 # the process's start to here: Python, JAX, the imports
    frame = cached_frame(info, runs.data_cache_dir())
    frame_s, rows = time.perf_counter() - t0, []
    for name in args.calls:
        say(f"{name}: {CALLS[name]}")
        t1 = time.perf_counter()
        configs, dataset = _call_configs(name, info, frame)
        load_s = time.perf_counter() - t1 + (frame_s if not rows else 0.0)     # the first one built the frame
        rows.append(time_training_call(name, configs, dataset, load_s=load_s))
        r = rows[-1]
        print(f"{name}: {r['wall_s']:.1f} s = compile {r['compile_s']:.1f} s ({r['compile_cache']}) + {r['steps']:,} "
              f"steps x {r['step_ms']:.2f} ms + evaluation {r['evaluate_s']:.1f} s; load {r['load_s']:.1f} s; "
              f"{r['models']} model(s), batch {r['batch_size']}, {r['mode']}; test RMSE {r['test_rmse_K']:.3f} K")
    Path(out).mkdir(parents=True, exist_ok=True)
    write_json(Path(out) / "calls.json", {"kind": "calls", "bench_hours": info["bench_hours"], "calls": rows})
    readme = next((r for r in rows if r["name"] == "readme"), None)
    if args.write_table and readme is not None:
        table_path = Path(args.table_path) if args.table_path else TABLE_FILE
        run = {"what": "the README example", "start_s": start_s, "evaluate_s": readme["evaluate_s"],
               "load_s_per_hour": readme["load_s"] / info["bench_hours"], "steps": readme["steps"],
               "step_ms": readme["step_ms"], "config": readme["config"], "compile_s": readme["compile_s"],
               "compile_cache": readme["compile_cache"]}
        bm.write_mode_table(bm.run_defaults(run), table_path)
        print(f"mode table: {table_path}")
    print(f"wrote {Path(out) / 'calls.json'}")
    return 0


def cmd_bench(args, signals: Signals) -> int:
    from complexndm_core.model.recurrence import TABLE_FILE
    from complexndm_core.runs.folder import new_run_name, runs_root
    from complexndm_core.speed import benchmark as bm

    lengths, batches = _bench_args(args, bm)

    def say(msg: str) -> None:                    # called before every case: the safe point of a signal
        signals.check("during the benchmark; nothing was written")
        if not args.no_progress:
            print(msg, file=sys.stderr, flush=True)

    out = args.out or str(runs_root() / new_run_name("bench-"))
    if args.calls:
        return _bench_calls(args, out, say)
    multi = None if args.multi is None else (args.multi or list(bm.MULTI_KS))
    from complexndm_core.speed.figure import speed_figure  # Plotly loads only for bench

    for batch in batches:
        res = bm.run_bench(lengths, args.modes, batch_size=batch, repeats=args.repeats, budget_s=args.budget_s,
                           seed=args.seed, forward=not args.no_forward, multi_ks=multi or (),
                           multi_batch_size=args.multi_batch_size, reference=not args.no_reference,
                           doubling=not args.no_doubling, progress=say, started=STARTED)
        paths = bm.write_results(res, out if len(batches) == 1 else f"{out}-b{batch}", figure=speed_figure(res))
        print(f"device: {res['device']['name']} ({res['device']['platform']})  batch: {res['batch_size']}  "
              f"repeats: {res['repeats']}  wall: {res['wall_s']:.0f} s")
        print(bm.format_table(res))
        print("targets: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in res["targets"].items()))
        if args.write_table:       # after each batch: a stopped run keeps what it measured
            table_path = Path(args.table_path) if args.table_path else TABLE_FILE
            bm.write_mode_table(bm.best_mode_table(res), table_path)
            print(f"mode table: {table_path}")
        print(f"wrote {paths['json']}, {paths['html']}")
    return 0


def cmd_sweep(args, signals: Signals) -> int:
    import shutil
    import tempfile

    from complexndm_core import sweeps
    from complexndm_core.readouts.experiment import data_info_for, prepare_data
    from complexndm_core.runs.folder import new_run_name, runs_root
    from complexndm_core.training.distributed import is_writer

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


STEP_TIMINGS = 5        # --time-step times at least this many calls after the trainer's warm-up,
STEP_TIMING_S = 2.0     # and calls for about this long, so that a moment's load elsewhere moves the median little


def time_grid_step(spec, info: dict, path: Path) -> int:
    """``complexndm grid --time-step FILE``: the first chunk's step (the first regime's models, on the
    grid's own windows), compiled and timed as the trainer calls it (``speed.trainer``; the program is
    the grid's, so the grid then finds it in the compilation cache), written to ``FILE``: ``{"kind":
    "grid-step", "budget", "regime", "models", "step_ms"`` (the median over at least
    :data:`STEP_TIMINGS` calls, about :data:`STEP_TIMING_S` seconds), ``"step_ms_all",
    "steps_per_call", "compile_s", "wall_s", "time"`` (``time.time()`` at the end), ``"device"}``."""
    import statistics
    import time

    import jax

    from complexndm_core.common.files import write_json
    from complexndm_core.readouts.experiment import prepare_data
    from complexndm_core.speed.trainer import time_trainer, trainer_call
    from complexndm_core.sweeps.grid import regime_chunks
    from complexndm_core.sweeps.kinds import data_config
    from complexndm_core.training.sharding import device_info

    t0 = time.perf_counter()
    regime = spec.regimes[0]
    dataset = prepare_data(data_config(spec.budget, **spec.changes), info)
    base, items, size = regime_chunks(spec, int(dataset.train.num_windows), regime)
    ready = trainer_call(base, key=jax.random.key(base.seed), configs=[c for c, _ in items[:size]], dataset=dataset)
    first = time_trainer(ready, 1)[0]
    ms = [first] + time_trainer(ready, max(STEP_TIMINGS, math.ceil(STEP_TIMING_S * 1e3 / (first * ready.n))) - 1)
    write_json(path, {"kind": "grid-step", "budget": spec.budget, "regime": regime, "models": size,
                      "step_ms": statistics.median(ms), "step_ms_all": ms, "steps_per_call": ready.n,
                      "compile_s": ready.compile_s, "wall_s": time.perf_counter() - t0, "time": time.time(),
                      "device": device_info()})
    print(f"{size} models of the {spec.budget} budget ({regime}): {statistics.median(ms):.2f} ms a step "
          f"({ready.n} a call), compiled in {ready.compile_s:.1f} s; wrote {path}")
    return 0
