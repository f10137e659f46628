"""``complexndm train``, ``evaluate`` and ``synth``: a run folder trained, its test metrics beside the
baselines (as Table III), and the built-in bench written as a CSV."""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from complexndm_core.cli.flags import (
    DEFAULT_BENCH_HOURS,
    RECIPES,
    SEED,
    add_config_flags,
    add_process_flags,
    bounded_int,
    config_from_args,
    positive_float,
)
from complexndm_core.cli.signals import STARTED, Interrupted, Signals, StopOnSignal

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.


def add_parsers(sub) -> None:
    """The ``train``, ``evaluate`` and ``synth`` subcommands."""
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
                        "follow complexndm_core.training.recipe's rule, sized so that the run learns; 'paper': "
                        "Config()'s values, the paper's Table IV, exactly")
    add_process_flags(t)
    add_config_flags(t)
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("evaluate", help="test metrics of a saved run, per target (as Table III)")
    e.add_argument("run", help="run folder")
    e.add_argument("--which", choices=["best", "last"], default="best", help="parameters to use (default: best)")
    e.add_argument("--data", default=None, help="evaluate on this CSV instead of the run's own data")
    e.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("synth", help="write the built-in PMSM bench data as a Kaggle-format CSV")
    s.add_argument("--out", required=True, help="CSV file to write")
    s.add_argument("--hours", type=positive_float, default=DEFAULT_BENCH_HOURS, help="hours of 2 Hz data (default: 20 h)")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the drive cycles (default: 0)")
    s.add_argument("--motor-seed", type=SEED, default=0,
                   help="the motor of the family (complexndm_core.data.motors, docs/pmsm_bench.md): 0, the "
                        "default, is the bench's own motor; another seed draws other capacities, conductances, "
                        "losses, coolant, ambient, sensors and drive styles")
    s.add_argument("--profiles", type=bounded_int(4), default=None, metavar="N",
                   help="exactly N profiles whose lengths spread as the real set's (its 185 h are 69 profiles of "
                        "about 20 minutes to 6 hours); default: sessions of 0.5-3 h")
    s.set_defaults(func=cmd_synth)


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


def _load(args, config, signals: Signals):
    """``(info, dataset)``: the run's data loaded (``info`` gains ``load_s`` and ``start_s``, the
    process's start to the load, what the estimates read), its warnings and profiles printed."""
    import warnings

    from complexndm_core import runs
    from complexndm_core.readouts.experiment import cached_frame, data_info_for, prepare_data

    info = data_info_for(args.data, args.bench_seed, args.bench_hours)
    print(f"loading data: {info['source']}", file=sys.stderr)
    t0 = time.perf_counter()
    with warnings.catch_warnings():     # Dataset.warnings says each once, below
        warnings.simplefilter("ignore")
        dataset = prepare_data(config, info, frame=cached_frame(info, runs.data_cache_dir()))
    info = {**info, "load_s": time.perf_counter() - t0, "start_s": t0 - STARTED}   # data.json: what the estimates read
    for w in dataset.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"profiles: test {_used(dataset.test)}; validation {_used(dataset.val)}; "
          f"training {len(dataset.train.profile_slices)} profile(s)", file=sys.stderr)
    signals.check("while loading the data, before the first training step")
    return info, dataset


def _plan_line(plan, info: dict) -> None:
    """The plan line: the plan and its expected duration (``training.estimate``: the compile, the
    steps and the evaluation as this machine measured them, the loading as it took)."""
    import dataclasses

    import jax

    from complexndm_core import runs
    from complexndm_core.training.estimate import Part, estimate

    est = estimate(plan.config, plan.total_steps, info["source"], runs.runs_root(), [],
                   cache_on=bool(jax.config.jax_compilation_cache_dir), data_info=info)
    est = dataclasses.replace(est, load=Part(info["load_s"] + info["start_s"], "this run")).describe(markdown=False)
    print(f"{plan.describe()}; {est[0].lower()}{est[1:]}", file=sys.stderr, flush=True)


def _train(args, plan, dataset, info, signals: Signals, out, writer: bool):
    """``loop.train`` with the command's callbacks: the stop on a signal, the step timer (whose
    line says the expected duration at the measured step) and a live Rerun view."""
    from complexndm_core.training.loop import train
    from complexndm_core.training.timer import StepTimer

    timer = StepTimer(lambda ms: print(plan.describe(ms), file=sys.stderr, flush=True), after=plan.whole_window_start())
    callbacks = [StopOnSignal(signals), timer]
    live = _live_rerun(args.rerun, plan.config, dataset) if args.rerun is not None else None
    if live is not None:
        callbacks.append(live)
    try:
        return train(plan.config, dataset, run_dir=out if writer else None, data_info=info,
                     progress=writer and not args.no_progress, callbacks=callbacks)
    finally:
        if live is not None:
            live.flush()
            live.rec.flush(timeout_sec=10.0)
            live.rec.disconnect()


def cmd_train(args, signals: Signals) -> int:
    from complexndm_core import runs
    from complexndm_core.training import recipe
    from complexndm_core.training.distributed import is_writer

    config = config_from_args(args)
    if args.rerun is not None:                  # a bad target fails before the data load, not after
        from complexndm_core.rerun.live import check_target

        check_target(args.rerun)
    user_set = {k[4:] for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    out = Path(args.out) if args.out else runs.runs_root() / runs.new_run_name()
    writer = is_writer()               # process 0 alone writes the run folder
    signals.check("before the run started")
    created = not out.exists()
    if writer:
        runs.claim_run(out, overwrite=args.overwrite)
    try:
        info, dataset = _load(args, config, signals)
        plan = recipe.plan(config, dataset.train.num_windows, args.recipe, user_set)
        _plan_line(plan, info)
        result = _train(args, plan, dataset, info, signals, out, writer)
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
    stop = _stop_after(result, plan, signals, out, writer)
    if writer and stop is None:
        _save_anatomy(out)
    if writer:
        runs.release_run(out)
    s = result.summary
    print(f"run: {out}" if writer else "run: written by process 0")
    print(f"device: {s['device']}  mode: {s['mode']}  params: {s['n_params']}  steps: {s['steps']}  "
          f"step: {s['step_ms']:.2f} ms  compile: {s['compile_s']:.1f} s  wall: {s['wall_s']:.1f} s")
    print(format_metrics(s))
    if stop is not None:
        raise stop
    return 0


def _stop_after(result, plan, signals: Signals, out: Path, writer: bool) -> Interrupted | None:
    """The signal that ended the run (or came during its evaluation), marked in its status; ``None``."""
    from complexndm_core import runs

    signum = signals.agreed()
    if signum is None:
        return None
    step = result.summary["steps"]
    where = (f"at step {step} of {plan.total_steps}" if result.summary["stopped"]
             else "during the final evaluation (which completed)")
    stop = Interrupted(signum, where, verb="stopped" if step else "interrupted")
    if writer:
        _mark_stopped(runs.Run(out), "stopped" if step else "interrupted", str(stop))
    return stop


def _save_anatomy(out: Path) -> None:
    """The run's anatomy saved beside its summary (``anatomy.after_training``); a failure is a warning."""
    from complexndm_core.common.text import one_line
    from complexndm_core.readouts.anatomy import after_training, anatomy_file

    t0 = time.perf_counter()
    try:
        after_training(out)
    except (ValueError, OSError) as e:
        print(f"warning: where the run errs was not saved ({one_line(e)})", file=sys.stderr)
    else:
        print(f"anatomy: {anatomy_file('best')} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)


def _live_rerun(target: str, config, dataset):
    """The live Rerun logger of ``train --rerun`` (complexndm_core.rerun.live), its sink attached."""
    from complexndm_core.rerun import live as rerun_live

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
    from complexndm_core.common import files

    kept = [f"the last good parameters are in {run.file('last.npz')}"] if run.file("last.npz").exists() else \
        ["no trained parameters were saved"]
    if run.file("summary.json").exists():
        kept.append("test metrics in summary.json")
    try:
        old = files.read_json(run.file("status.json"))
    except files.CheckpointError:
        old = {}
    old = {k: v for k, v in old.items() if k not in ("state", "message", "time")} if isinstance(old, dict) else {}
    runs.write_status(run.path, state, f"{message}; {'; '.join(kept)}", **{**old, "pid": os.getpid()})
    runs.release_run(run.path)


def cmd_evaluate(args, signals: Signals) -> int:
    from complexndm_core.readouts.experiment import evaluate_run
    from complexndm_core.runs.folder import Run

    Run(args.run).check()              # every run file, so that a malformed one is one line here
    m = evaluate_run(args.run, which=args.which, source=args.data)
    bad = [k for k in ("test_rmse_K", "test_mse_K2", "test_linf_K") if not math.isfinite(m[k])]
    if bad:
        raise EvaluationError(f"the {args.which} parameters of {args.run} give non-finite test metrics "
                              f"({', '.join(bad)}): the model diverges on this data")
    print(format_metrics(m))
    return 0


class EvaluationError(RuntimeError):
    """The saved parameters give NaN or infinite metrics."""


def cmd_synth(args, signals: Signals) -> int:
    from complexndm_core.common.files import atomic_write_bytes
    from complexndm_core.data.bench import simulate_bench
    from complexndm_core.data.motors import draw_motor

    df = simulate_bench(seed=args.seed, hours=args.hours, profiles=args.profiles, params=draw_motor(args.motor_seed))
    atomic_write_bytes(Path(args.out), df.to_csv(index=False).encode())
    motor = f", motor {args.motor_seed}" if args.motor_seed else ""
    print(f"wrote {len(df)} rows ({df.profile_id.nunique()} profiles{motor}) to {args.out}")
    return 0
