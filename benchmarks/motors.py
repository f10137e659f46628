"""The learn recipe over the family of motors (``complexndm_core.data.motors``): the README's example
and the CLI's defaults trained on each motor's 20 h bench, with, per target, the model over the
linear baseline, the first step over persistence and the growth of the error with k beside the
linear model's. One JSON file per run under ``results/motors/<name>/``; ``--report`` reads them
back into the tables and ``results/motors/<name>.json`` (what the Where it errs page shows).

    PYTHONPATH=. python benchmarks/motors.py --set check --seeds 0 1 2          # the recipe, every check motor
    PYTHONPATH=. python benchmarks/motors.py --set tune --motors 1 2 --spec exact_start=off --name no-start
    PYTHONPATH=. python benchmarks/motors.py --report --name recipe

Each motor's bench has the drive-cycle seed equal to its motor seed (``complexndm synth --seed N
--motor-seed N``); ``--seeds`` are the training seeds (initialisation, window subset, batch order).
A run trains exactly what ``complexndm train`` would for the budget's flags plus ``--spec``'s
(``Config`` fields, ``a=1,b=x``; a named field is kept as given, as a user's flag). A spec is
refused on the check motors: they are scored only at the recipe as it is. Runs that exist are
skipped, so a long loop can be cut into short commands (one motor and budget a command, each
under the CPU lock) and picked up where it stopped.

The three targets, per target and run: the model's RMSE at most ``LINEAR_RATIO`` (0.85) times the
linear baseline's; the first step (k = 1) within ``FIRST_RATIO`` (2) times persistence's; the error
at k = L at most ``GROWTH_RATIO`` (1.5) times the error at k = L/4, or at most the linear
baseline's at k = L.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from complexndm_core.common.files import read_json, write_json
from complexndm_core.data.bench import simulate_bench
from complexndm_core.data.frames import TARGET_COLS
from complexndm_core.data.motors import CHECK_MOTORS, TUNING_MOTORS, draw_motor, tuning_motor
from complexndm_core.model.config import Config
from complexndm_core.readouts.anatomy import growth_slopes
from complexndm_core.readouts.experiment import data_info_for, prepare_data
from complexndm_core.training import recipe
from complexndm_core.training.loop import train

RESULTS = Path(__file__).resolve().parent.parent / "results" / "motors"
BUDGETS = {"readme": {"epochs": 3, "num_samples": 20_000}, "cli": {}}   # the README's example; no flags
BUDGET_NAMES = {"readme": "README example", "cli": "CLI defaults"}
BENCH_HOURS = 20.0
LINEAR_RATIO, FIRST_RATIO, GROWTH_RATIO = 0.85, 2.0, 1.5


def spec_fields(spec: str) -> dict:
    """``"a=1,b=x"`` -> ``Config`` fields with their types (``-`` or empty: none); a bool is 1/0/true/false."""
    out = {}
    for kv in (spec.split(",") if spec not in ("", "-") else []):
        k, v = kv.split("=")
        kind = type(getattr(Config(), k))
        out[k] = v.lower() in ("1", "true", "on") if kind is bool else kind(v)
    return out


def run_file(name: str, motor: int, budget: str, seed: int, root: Path = RESULTS) -> Path:
    return root / name / f"m{motor:02d}-{budget}-s{seed}.json"


def per_target(summary: dict, curves: dict) -> dict:
    """The three targets' numbers for each target from a run's ``summary.json`` and ``by_step.json``."""
    model, lin = (np.asarray([curves["rmse_K"][m][t] for t in TARGET_COLS]).T for m in ("model", "linear"))
    pers = np.asarray([curves["rmse_K"]["persistence"][t] for t in TARGET_COLS]).T
    L = model.shape[0]
    q = max(L // 4, 1) - 1
    slope_m, slope_l = growth_slopes(model), growth_slopes(lin)
    out = {}
    for j, t in enumerate(TARGET_COLS):
        m = summary["per_target"][t]["rmse_K"]
        li = summary["baselines"]["linear"]["per_target"][t]["rmse_K"]
        growth = model[-1, j] / model[q, j]
        out[t] = {"model": m, "linear": li, "persistence": summary["baselines"]["persistence"]["per_target"][t]["rmse_K"],
                  "ratio_linear": m / li, "first_model": model[0, j], "first_persistence": pers[0, j],
                  "first_ratio": model[0, j] / pers[0, j], "model_L4": model[q, j], "model_L": model[-1, j],
                  "linear_L": lin[-1, j], "growth": growth, "slope_model_mK": 1e3 * slope_m[j],
                  "slope_linear_mK": 1e3 * slope_l[j],
                  "ok": {"linear": bool(m / li <= LINEAR_RATIO), "first": bool(model[0, j] / pers[0, j] <= FIRST_RATIO),
                         "growth": bool(growth <= GROWTH_RATIO or model[-1, j] <= lin[-1, j])}}
        out[t] = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in out[t].items()}
    return out


def run_one(motor: int, budget: str, seed: int, spec: str, frame, keep: Path | None = None) -> dict:
    """Train one budget on one motor's frame exactly as ``complexndm train`` plans it; the record.
    ``keep``: the run folder to write (a run of ``complexndm diagnose``), else a temporary one."""
    fields = {**BUDGETS[budget], **spec_fields(spec)}
    cfg = Config(seed=seed).replace(**fields)
    info = data_info_for("synthetic", motor, BENCH_HOURS, motor)
    ds = prepare_data(cfg, info, frame=frame)
    cfg = recipe.plan(cfg, ds.train.num_windows, "learn", user_set=set(fields) | {"seed"}).config
    with tempfile.TemporaryDirectory() as tmp:
        folder = keep or Path(tmp) / "run"
        t0 = time.perf_counter()
        res = train(cfg, ds, run_dir=folder, progress=False, data_info=info)
        wall = time.perf_counter() - t0
        curves = read_json(folder / "by_step.json")
    s = res.summary
    return {"motor": motor, "set": "check" if motor in CHECK_MOTORS else "tune", "budget": budget, "seed": seed,
            "spec": spec, "steps": s["steps"], "wall_s": round(wall, 1), "step_ms": s["step_ms"],
            "plan": {k: getattr(cfg, k) for k in ("epochs", "batch_size", "peak_lr", "exact_start", "loss_weights")},
            "config": {k: v for k, v in cfg.to_dict().items() if v != getattr(Config(), k)},
            "test_rmse_K": s["test_rmse_K"], "linear_rmse_K": s["baselines"]["linear"]["test_rmse_K"],
            "persistence_rmse_K": s["baselines"]["persistence"]["test_rmse_K"],
            "targets": per_target(s, curves),
            "curves": {m: {t: [round(v, 4) for v in curves["rmse_K"][m][t]] for t in TARGET_COLS}
                       for m in ("model", "linear", "persistence")}}


def line(rec: dict) -> str:
    """One run in a line: per target model/linear, first step/persistence, growth and the slopes."""
    cells = []
    for t, v in rec["targets"].items():
        flag = "" if all(v["ok"].values()) else " !" + "".join(k[0] for k, ok in v["ok"].items() if not ok)
        cells.append(f"{t.replace('stator_', '')} {v['ratio_linear']:.2f}x lin, 1st {v['first_ratio']:.1f}x pers, "
                     f"L/(L/4) {v['growth']:.2f}, slope {v['slope_model_mK']:+.2f} (lin {v['slope_linear_mK']:+.2f}) "
                     f"mK/step{flag}")
    return (f"motor {rec['motor']:2d} {rec['budget']:6s} seed {rec['seed']} {rec['test_rmse_K']:.3f} K "
            f"(lin {rec['linear_rmse_K']:.3f}, pers {rec['persistence_rmse_K']:.2f}), {rec['steps']} steps "
            f"{rec['wall_s']:.0f} s | " + " | ".join(cells))


def summarise(records: list[dict]) -> dict:
    """Per motor and budget, per target: mean, min and max over seeds of each number, and whether
    every seed met each target; over all: how many (motor, budget, seed, target) met each."""
    groups: dict = {}
    for r in records:
        groups.setdefault((r["motor"], r["budget"]), []).append(r)
    rows = []
    for (motor, budget), rs in sorted(groups.items()):
        row = {"motor": motor, "set": rs[0]["set"], "budget": budget, "seeds": sorted(r["seed"] for r in rs),
               "test_rmse_K": _spread([r["test_rmse_K"] for r in rs]), "linear_rmse_K": rs[0]["linear_rmse_K"],
               "targets": {}}
        for t in TARGET_COLS:
            vals = [r["targets"][t] for r in rs]
            row["targets"][t] = {k: _spread([v[k] for v in vals]) for k in
                                 ("model", "linear", "ratio_linear", "first_ratio", "growth", "slope_model_mK",
                                  "slope_linear_mK", "model_L", "linear_L")}
            row["targets"][t]["ok"] = {k: all(v["ok"][k] for v in vals) for k in ("linear", "first", "growth")}
        rows.append(row)
    met = {k: sum(r["targets"][t]["ok"][k] for r in records for t in TARGET_COLS) for k in ("linear", "first", "growth")}
    return {"rows": rows, "runs": len(records), "met": met, "of": len(records) * len(TARGET_COLS),
            "targets": {"linear_ratio": LINEAR_RATIO, "first_ratio": FIRST_RATIO, "growth_ratio": GROWTH_RATIO}}


def _spread(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}


def report(name: str, root: Path = RESULTS) -> dict:
    """Read every run of ``name`` back, print the tables and write ``<root>/<name>.json``."""
    records = [read_json(p) for p in sorted((root / name).glob("m*-*-s*.json"))]
    if not records:
        raise SystemExit(f"no runs under {root / name}")
    summary = {"name": name, **summarise(records)}
    for r in summary["rows"]:
        print(f"motor {r['motor']:2d} ({r['set']}) {BUDGET_NAMES[r['budget']]:14s} seeds {r['seeds']}: "
              f"{_fmt(r['test_rmse_K'], 3)} K (linear {r['linear_rmse_K']:.3f} K)")
        for t, v in r["targets"].items():
            bad = [k for k, ok in v["ok"].items() if not ok]
            print(f"    {t:15s} model/linear {_fmt(v['ratio_linear'])}  first/pers {_fmt(v['first_ratio'])}  "
                  f"L/(L/4) {_fmt(v['growth'])}  slope {_fmt(v['slope_model_mK'])} mK/step "
                  f"(linear {_fmt(v['slope_linear_mK'])}){'  MISSES ' + ', '.join(bad) if bad else ''}")
    of = summary["of"]
    print(f"{summary['runs']} runs: model <= {LINEAR_RATIO}x linear in {summary['met']['linear']} of {of} targets, "
          f"first step <= {FIRST_RATIO}x persistence in {summary['met']['first']}, growth in "
          f"{summary['met']['growth']}")
    write_json(root / f"{name}.json", summary)
    return summary


def _fmt(s: dict, digits: int = 2) -> str:
    return f"{s['mean']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def motors_of(which: str, chosen) -> list[int]:
    """The motors of a run: ``chosen`` (each checked against the set) or the whole set."""
    pool = CHECK_MOTORS if which == "check" else (0,) + TUNING_MOTORS
    motors = list(chosen) if chosen else list(pool)
    stray = [m for m in motors if m not in pool]
    if stray:
        raise SystemExit(f"motor(s) {stray} are not {which} motors ({list(pool)})")
    return motors


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--set", choices=["tune", "check"], default="tune")
    p.add_argument("--motors", type=int, nargs="+", default=None, help="default: every motor of the set")
    p.add_argument("--budgets", nargs="+", choices=list(BUDGETS), default=list(BUDGETS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--spec", default="-", help="Config fields a user would set, a=1,b=x (tuning motors only)")
    p.add_argument("--name", default="recipe", help="the results folder's name under results/motors")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--report", action="store_true", help="only read the runs of --name back and report them")
    p.add_argument("--keep-runs", type=Path, default=None, metavar="DIR",
                   help="keep each run folder as DIR/<name>/<run> (for complexndm diagnose)")
    a = p.parse_args(argv)
    if a.report:
        report(a.name, a.out)
        return 0
    if a.set == "check" and spec_fields(a.spec):
        p.error("the check motors are scored only at the recipe as it is: no --spec")
    for motor in motors_of(a.set, a.motors):
        frame = simulate_bench(seed=motor, hours=BENCH_HOURS,
                               params=tuning_motor(motor) if a.set == "tune" else draw_motor(motor))
        for budget in a.budgets:
            for seed in a.seeds:
                path = run_file(a.name, motor, budget, seed, a.out)
                if path.exists():
                    continue
                keep = a.keep_runs / a.name / path.stem if a.keep_runs else None
                rec = run_one(motor, budget, seed, a.spec, frame, keep)
                write_json(path, rec)
                print(line(rec), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
