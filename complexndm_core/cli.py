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
    return p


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


COMMANDS = {"train": cmd_train, "evaluate": cmd_evaluate, "synth": cmd_synth, "rerun": cmd_rerun}


def _sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    from complexndm_core.data import DataError
    from complexndm_core.runs import CheckpointError

    args = build_parser().parse_args(argv)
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
