"""``complexndm diagnose``, ``rerun`` and ``whatif``: where a run errs, its hidden states in Rerun, and
its temperatures over a drive cycle the user makes up."""
from __future__ import annotations

import time

from complexndm_core.cli.flags import DEFAULT_BENCH_HOURS, SEED, bounded_int, limit_flag, positive_float
from complexndm_core.cli.signals import Signals

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.


def add_parsers(sub) -> None:
    """The ``diagnose``, ``rerun`` and ``whatif`` subcommands."""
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
    d.set_defaults(func=cmd_diagnose)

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
    r.set_defaults(func=cmd_rerun)
    add_whatif_parser(sub)


def add_whatif_parser(sub) -> None:
    """The ``whatif`` subcommand (complexndm_core.readouts.whatif, .cycles, .ensemble)."""
    w = sub.add_parser("whatif", help="runs' temperatures over a drive cycle you make up, with the baselines",
                       description="Estimate the four temperatures over a drive cycle (a CSV of segments: "
                                   "duration_s, motor_speed, torque, coolant, ambient; or 2 Hz rows in the "
                                   "Kaggle columns; or the name of a saved cycle) from held start temperatures, "
                                   "beside the linear baseline and persistence, and the bench's true temperatures "
                                   "when the runs were trained on the bench. With several runs (e.g. the seeds "
                                   "of one plan: --seeds) every estimate comes with the band they span. Warns "
                                   "where the cycle leaves the training range and flags each estimate there.")
    w.add_argument("run", nargs="+", help="run folder(s): several give the band they span")
    w.add_argument("--seeds", action="store_true",
                   help="add every run beside the first one trained as it was but for the seed (its plan's seeds)")
    w.add_argument("--cycle", required=True,
                   help="the drive cycle: a CSV file (docs/cli.md), or the name of a cycle saved in the runs "
                        "root's cycles/ folder")
    w.add_argument("--save-cycle", metavar="NAME", default=None,
                   help="also save the cycle under NAME (in the runs root's cycles/ folder), to pick it again by "
                        "name here or on the What if page")
    w.add_argument("--out", default=None, help="write the estimates to this CSV file")
    w.add_argument("--which", choices=["best", "last", "init"], default="best",
                   help="parameters of the runs to use (default: best)")
    w.add_argument("--start", type=float, nargs=4, metavar=("PM", "YOKE", "TOOTH", "WINDING"), default=None,
                   help="start temperatures, °C (default: a recorded cycle's first measured ones, else the "
                        "first coolant temperature)")
    w.add_argument("--limit", type=limit_flag, action="append", default=[], metavar="TARGET=°C",
                   help="report when TARGET first reaches this temperature (repeatable), e.g. stator_winding=120")
    w.add_argument("--anchor", action="store_true",
                   help="start every window from a recorded cycle's measured temperatures (the Predictions "
                        "page's protocol) instead of the estimates")
    w.set_defaults(func=cmd_whatif)


def cmd_diagnose(args, signals: Signals) -> int:
    import json

    from complexndm_core.readouts.anatomy import cached_run_anatomy, default_steps, text_report
    from complexndm_core.readouts.experiment import cached_frame
    from complexndm_core.runs.folder import Run, data_cache_dir

    run = Run(args.run)
    run.check()
    info = run.data_info()
    a = cached_run_anatomy(run, args.which, frame=lambda: cached_frame(info, data_cache_dir()), n_bins=args.bins,
                           n_worst=args.worst)
    ks = args.k or default_steps(run.config().estimation_length)
    print(json.dumps(a.to_dict(ks)) if args.json else text_report(a, ks))
    return 0



def cmd_rerun(args, signals: Signals) -> int:
    import numpy as np

    if (args.save is None) == (args.connect is None):
        raise ValueError("give exactly one of --save PATH and --connect URL")
    fresh = args.run == "fresh"
    if fresh and args.training:
        raise ValueError("--training needs a run folder: a fresh model has no training log")
    from complexndm_core.rerun import content as rerun_content, serve as rerun_serve

    if not fresh:
        from complexndm_core.runs.folder import Run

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



def cmd_whatif(args, signals: Signals) -> int:
    from pathlib import Path

    from complexndm_core.readouts import cycles, ensemble, whatif as wi
    from complexndm_core.runs.folder import Run, list_runs

    unknown = [name for name, _ in args.limit if name not in wi.TARGET_COLS]
    if unknown:
        raise ValueError(f"--limit names {', '.join(map(repr, unknown))}, not one of {', '.join(wi.TARGET_COLS)}")
    runs = [Run(r) for r in args.run]
    if args.seeds:
        seeds = ensemble.same_plan_runs(runs[0], list_runs(Path(runs[0].path).resolve().parent))
        runs += [r for r in seeds if all(Path(r.path).resolve() != Path(x.path).resolve() for x in runs)]
    for r in runs:
        r.check()
    table = cycles.read_table(args.cycle) if Path(args.cycle).is_file() or args.cycle.endswith(".csv") \
        else cycles.load_cycle(args.cycle)
    cycle = cycles.read_cycle(table)
    if args.save_cycle is not None:
        print(f"saved the cycle as {cycles.save_cycle(args.save_cycle, table)}")
    start = cycles.check_start(args.start) if args.start is not None else None
    ens = ensemble.Ensemble(tuple(Path(r.path).name for r in runs), tuple(
        wi.run_whatif(r, cycle, start, which=args.which, anchor=args.anchor) for r in runs))
    _print_whatif(cycle, ens, dict(args.limit))
    if args.out is not None:
        ensemble.write_estimates(args.out, ens)
        print(f"wrote {len(ens.time_s)} rows to {args.out}")
    return 0


def _print_whatif(cycle, ens, limits: dict) -> None:
    """The what-if's lines: the cycle, the runs, the warnings, the limits and the error against the bench."""
    from complexndm_core.readouts import ensemble, whatif as wi

    first = ens.first
    print(f"cycle: {cycle.kind}, {cycle.hours:.2f} h, {len(first.time_s)} steps of {first.dt_s:g} s; start "
          + ", ".join(f"{t} {v:.1f} °C" for t, v in zip(wi.TARGET_COLS, first.start_c)))
    print(f"runs ({len(ens.names)}): {', '.join(ens.names)}")
    for note in cycle.notes:
        print(f"note: {note}")
    for w in ens.warnings():
        print(f"warning: {w.sentence()}")
    for line in ensemble.limit_readout(ens, limits):
        print(line)
    rows = ensemble.error_rows(ens)
    if rows is None:
        print("no bench truth: the runs were not trained on the bench")
        return
    print("RMSE (K) against the bench's truth" + (" (median over the runs)" if len(ens.names) > 1 else "") + ":")
    for r in rows:
        print(f"  {r['target']:<15}" + "  ".join(f"{k.removesuffix(' RMSE (K)').removesuffix(' (K)')} {v:6.2f}"
                                                for k, v in r.items() if k != "target"))
