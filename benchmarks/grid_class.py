"""Time the Train a grid page's class preset end to end, as the page runs it: the command of
``explorer.grid_jobs.grid_argv`` for ``sweeps.grid.GRID_PRESETS["class"]`` (Table II's three phases on
the rings [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, both regimes, budget default), a process of its
own, the bench simulated first, from a fresh compilation cache unless ``--warm``.

    .venv/bin/python benchmarks/grid_class.py --out /tmp/grid-class \
        --record results/bench/grid-class.json --repeats 3

Times the page's step first (``complexndm grid --time-step``, as the page runs it before Start).
Prints every chunk (models, steps, compile, training, wall) and the total, the step timed before the
grid beside the first chunk's, and the test RMSE of every model against persistence. ``--record``
writes the measurement (date, command, device, chunks, wall time, the step timed before it, each
regime's models against persistence; with ``--repeats``, the means of several grids run in a row)
atomically to the file the grid page reads its estimate and its caption from
(``grid_jobs.class_record``).
"""
import argparse
import datetime
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from complexndm_core.common import files
from complexndm_core.readouts.experiment import data_info_for
from complexndm_core.sweeps.grid import GRID_PRESETS
from complexndm_core.training.sharding import device_info
from explorer import grid_jobs


def regime_summary(models: list[dict]) -> dict:
    """``{regime: {"n", "beat", "lo", "hi"}}``: each regime's models, how many beat persistence, and
    the lowest and highest test RMSE (K)."""
    out = {}
    for regime in dict.fromkeys(m["regime"] for m in models):
        rmse = [m["test_rmse_K"] for m in models if m["regime"] == regime]
        beat = sum(m["persistence_ratio"] < 1.0 for m in models if m["regime"] == regime)
        out[regime] = {"n": len(rmse), "beat": int(beat), "lo": min(rmse), "hi": max(rmse)}
    return out


def time_step(path: Path, env: dict) -> dict:
    """The grid page's timing of the class preset's step (``complexndm grid --time-step``), run just
    before the grid in the same environment (``grid_jobs.step_timing_argv``)."""
    argv = grid_jobs.step_timing_argv(path, GRID_PRESETS["class"], data_info_for("synthetic"))
    done = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode:
        sys.exit(f"timing the step failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    return files.read_json(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/grid-class", help="grid folder (replaced)")
    ap.add_argument("--record", type=Path, help="write the measurement here (results/bench/grid-class.json)")
    ap.add_argument("--warm", action="store_true", help="use the compilation cache the CLI would (beside the runs folder)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="grids run one after another; the record keeps their means (default: 1)")
    args = ap.parse_args()
    folder = Path(args.out)
    env = dict(os.environ)
    if not args.warm:
        env["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="grid-class-cache-")
    done = [one_grid(folder, env) for _ in range(args.repeats)]
    if args.record:
        write_record(args.record, done)


def one_grid(folder: Path, env: dict) -> tuple[dict, dict, float]:
    """``(step timing, results.json, wall s)`` of one class grid into ``folder`` (replaced), its step
    timed just before it; each printed."""
    shutil.rmtree(folder, ignore_errors=True)
    argv = grid_jobs.grid_argv(folder, GRID_PRESETS["class"], data_info_for("synthetic"))
    timing = time_step(folder.with_name(folder.name + "-step.json"), env)
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        sys.exit(f"the grid failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    res = files.read_json(folder / "results.json")
    print(f"{len(res['models'])} models, wall {wall:.0f} s from the process start (grid {res['wall_s']:.0f} s)")
    for c in res["chunks"]:
        print(f"  {c['regime']}: {c['models']} models x {c['steps']} steps: compile {c['compile_s']:.1f} s, "
              f"training {c['train_s']:.1f} s ({1e3 * c['train_s'] / c['steps']:.1f} ms a step), wall {c['wall_s']:.1f} s")
    first = res["chunks"][0]
    print(f"  the step timed before the grid: {timing['step_ms']:.1f} ms ({timing['models']} models), "
          f"in the first chunk {1e3 * first['train_s'] / first['steps']:.1f} ms")
    for m in res["models"]:
        print(f"  {m['regime']} seed {m['seed']} {m['phase_pi']:g}π [{m['r_min']:g}, {m['r_max']:g}]: "
              f"{m['test_rmse_K']:.2f} K ({m['persistence_ratio']:.2f}x persistence), "
              f"{100 * m['drift']['in_wedge']:.0f} % in the wedge")
    return timing, res, wall


def write_record(path: Path, done: list[tuple[dict, dict, float]]) -> None:
    """The record of the grids ``done``: each chunk's times, the step timing and the walls as their
    means (every grid's kept under ``"grids"``), the models of the last grid."""
    mean = lambda xs: round(statistics.fmean(xs), 3)
    res = done[-1][1]
    chunks = [{**{k: c[k] for k in ("regime", "models", "steps")},
               **{k: mean([d[1]["chunks"][i][k] for d in done]) for k in ("compile_s", "train_s", "wall_s")}}
              for i, c in enumerate(res["chunks"])]
    dev = device_info()
    files.write_json(path, {
        "kind": grid_jobs.CLASS_RECORD_KIND,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        "command": ".venv/bin/python " + shlex.join(["benchmarks/grid_class.py", *sys.argv[1:]]),
        "device": (f"{os.cpu_count()} CPU cores" if dev["platform"] == "cpu" else f"{dev['count']} x {dev['name']}"),
        "chunks": chunks,
        "step_timing": {"models": done[-1][0]["models"], "step_ms": mean([d[0]["step_ms"] for d in done]),
                        "compile_s": mean([d[0]["compile_s"] for d in done])},
        "wall_s": round(statistics.fmean(d[2] for d in done), 1),
        "job_wall_s": round(statistics.fmean(d[1]["wall_s"] for d in done), 1),
        "grids": [{"step_ms": round(d[0]["step_ms"], 2), "wall_s": round(d[2], 1),
                   "train_s": [round(c["train_s"], 1) for c in d[1]["chunks"]]} for d in done],
        "persistence_rmse_K": res["models"][0]["test_rmse_K"] / res["models"][0]["persistence_ratio"],
        "regimes": regime_summary(res["models"])})
    print(f"wrote {path}")

if __name__ == "__main__":
    main()
