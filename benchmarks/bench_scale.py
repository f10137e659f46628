"""How each stage grows with the hours of data: wall time and peak RSS at several sizes.

``python benchmarks/bench_scale.py [--hours 20 60 185] [--work /tmp/scale]`` writes the scale bench
at each size (``complexndm synth --hours H --profiles N``, ``N = 69 H / 185``: the real set's 69
profiles over 185 h, with its spread of lengths) and runs every stage on it in a process of its
own, so that each stage's peak RSS (``os.wait4``'s ``ru_maxrss``) is its own:

* ``synth``: the CSV written by ``complexndm synth``;
* ``load``: ``data.read_csv`` of it;
* ``windowing``: ``experiment.prepare_data`` (Table IV's windows, the splits), after the load;
* ``linear fit``: ``baselines.fit_linear`` on the training split, after the windowing;
* ``epoch``: ``complexndm train --epochs 1`` (the learn recipe's plan for one epoch, the whole
  command: load, windows, compile, training, evaluation, baselines);
* ``evaluation``: ``experiment.evaluate_run`` of that run (it loads the data again);
* ``profile``: the Predictions page's profile (``explorer.compute.run_profile``, test profile 65), from
  cold caches (the CSV loaded, the model run over the profile);
* ``rrd``: ``complexndm rerun RUN --profile 65 --save``, a Rerun recording of that profile.

Each stage's time is its own work (after what it needs is loaded) where the stage can be separated
from the load, the fastest of ``--repeats`` runs of it in its process (a stage of a fraction of a
second is not read off one run on a busy machine), else the whole process's, once. It prints a table of time and peak RSS per size and the
exponent of each, the slope of log(value) against log(hours) fitted over the sizes (1: linear).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REAL_HOURS, REAL_PROFILES = 185.0, 69      # the real data set: 185 h at 2 Hz in 69 profiles
PROFILE = 65                               # a test profile: its length does not change with the hours

PRELUDE = r"""
import json, sys, time
a = json.loads(sys.argv[1])
def timed(work, **extra):
    best, out = float("inf"), None
    for _ in range(a["repeats"]):
        out = None                                    # the last result is freed before the next is made
        t0 = time.perf_counter()
        out = work()
        best = min(best, time.perf_counter() - t0)
    print(json.dumps({"s": best, **{k: f(out) for k, f in extra.items()}}), flush=True)
    return out
"""
LOAD = "from complexndm_core.data.frames import read_csv\n"
PREPARE = ("from complexndm_core.model.config import Config\nfrom complexndm_core.readouts.experiment import prepare_data\n"
           "prepare = lambda df: prepare_data(Config(), {'source': a['csv']}, frame=df)\n")
SNIPPETS = {
    "load": LOAD + "timed(lambda: read_csv(a['csv']), rows=len)",
    "windowing": LOAD + PREPARE + "df = read_csv(a['csv'])\ntimed(lambda: prepare(df), windows=lambda ds: ds.train.num_windows)",
    "linear fit": LOAD + PREPARE + ("from complexndm_core import baselines\nds = prepare(read_csv(a['csv']))\n"
                                    "timed(lambda: baselines.fit_linear(ds.train, ds.prediction_length, ds.estimation_length))"),
    "evaluation": ("from complexndm_core.readouts.experiment import evaluate_run\n"
                   "timed(lambda: evaluate_run(a['run']), rmse_K=lambda m: m['test_rmse_K'])"),
    # every repeat from cold caches (st.cache_data, and the data frame's st.cache_resource), as a first visit
    "profile": ("import logging\nlogging.disable(logging.WARNING)\nimport streamlit as st\nfrom explorer import compute\n"
                "def cold():\n    st.cache_data.clear()\n    st.cache_resource.clear()\n"
                "    return compute.run_profile(a['run'], 'best', 0.0, a['profile'])\n"
                "timed(cold, steps=lambda p: len(p.hours))"),
}
STAGES = ("synth", "load", "windowing", "linear fit", "epoch", "evaluation", "profile", "rrd")


def profiles_for(hours: float) -> int:
    """Profiles of the scale bench at ``hours``: the real set's density (69 in 185 h), at least 4."""
    return max(4, round(REAL_PROFILES * hours / REAL_HOURS))


def fit_exponent(sizes, values) -> float:
    """Slope of ``log(values)`` against ``log(sizes)`` (least squares): ``values ~ sizes ** slope``."""
    x, y = np.log(np.asarray(sizes, np.float64)), np.log(np.asarray(values, np.float64))
    if len(x) < 2 or np.ptp(x) == 0:
        raise ValueError("an exponent needs at least two different sizes")
    return float(np.polyfit(x, y, 1)[0])


def measure(argv: list[str], env: dict) -> dict:
    """Run ``argv`` to its end: ``{"wall_s", "rss_mb", "rc", "out", "err"}`` with the process's own
    peak RSS (``os.wait4``), its stdout and the tail of its stderr."""
    out, err = Path(os.environ.get("TMPDIR", "/tmp")) / f"scale-{os.getpid()}.out", \
        Path(os.environ.get("TMPDIR", "/tmp")) / f"scale-{os.getpid()}.err"
    t0 = time.perf_counter()
    with out.open("w") as fo, err.open("w") as fe:
        p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=fo, stderr=fe)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    res = {"wall_s": wall, "rss_mb": usage.ru_maxrss / 1024, "rc": p.returncode, "out": out.read_text(),
           "err": err.read_text()[-1500:]}
    out.unlink(missing_ok=True)
    err.unlink(missing_ok=True)
    return res


def stage_command(stage: str, hours: float, work: Path, repeats: int = 1) -> list[str]:
    """The command of one stage at one size (files under ``work``); a stage of :data:`SNIPPETS` times
    its work ``repeats`` times in the one process and reports the fastest."""
    csv, run = work / f"bench-{hours:g}h.csv", work / f"run-{hours:g}h"
    cli = [sys.executable, "-m", "complexndm_core.cli"]
    if stage == "synth":
        return [*cli, "synth", "--hours", f"{hours:g}", "--profiles", str(profiles_for(hours)), "--out", str(csv)]
    if stage == "epoch":
        return [*cli, "train", "--data", str(csv), "--epochs", "1", "--no-progress", "--out", str(run), "--overwrite"]
    if stage == "rrd":
        return [*cli, "rerun", str(run), "--profile", str(PROFILE), "--save", str(work / f"profile-{hours:g}h.rrd")]
    args = {"csv": str(csv), "run": str(run), "profile": PROFILE, "repeats": int(repeats)}
    return [sys.executable, "-c", PRELUDE + SNIPPETS[stage], json.dumps(args)]


def stage_seconds(stage: str, res: dict) -> float:
    """The stage's own time: what its snippet printed (its fastest repeat), else the whole process's wall time."""
    if stage in SNIPPETS:
        return float(json.loads(res["out"].strip().splitlines()[-1])["s"])
    return res["wall_s"]


def run_stages(hours_list, work: Path, stages=STAGES, log=print, repeats: int = 1,
               blas_threads: int | None = None) -> dict:
    """``{stage: {hours: {"s", "rss_mb"}}}`` and the epoch's summary per size; ``blas_threads`` sets
    ``OPENBLAS_NUM_THREADS`` of every stage's process (NumPy's products; JAX has threads of its own)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = str(blas_threads)
    work.mkdir(parents=True, exist_ok=True)
    table = {s: {} for s in stages}
    for hours in hours_list:
        for stage in stages:
            res = measure(stage_command(stage, hours, work, repeats), env)
            if res["rc"] != 0:
                raise SystemExit(f"stage {stage} at {hours:g} h failed (rc {res['rc']}): {res['err']}")
            table[stage][hours] = {"s": stage_seconds(stage, res), "rss_mb": res["rss_mb"]}
            log(f"{hours:>6g} h  {stage:<11} {table[stage][hours]['s']:8.3g} s  {res['rss_mb']:8.0f} MB", flush=True)
            if stage == "epoch":
                log(res["err"].strip().splitlines()[-1] if res["err"].strip() else "", flush=True)
                log(res["out"], flush=True)
    return table


def format_table(table: dict, hours_list) -> str:
    """Markdown: stage, time and peak RSS at each size, and the exponent of each."""
    head = (["stage"] + [f"{h:g} h (s)" for h in hours_list] + ["time exp."]
            + [f"{h:g} h (MB)" for h in hours_list] + ["RSS exp."])
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for stage, by in table.items():
        s = [by[h]["s"] for h in hours_list]
        m = [by[h]["rss_mb"] for h in hours_list]
        cells = ([stage] + [f"{v:.3g}" for v in s] + [f"{fit_exponent(hours_list, s):.2f}"]
                 + [f"{v:.0f}" for v in m] + [f"{fit_exponent(hours_list, m):.2f}"])
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, nargs="+", default=[20.0, 60.0, REAL_HOURS],
                   help="sizes of the bench, hours (default: 20 60 185)")
    p.add_argument("--work", default="/tmp/complexndm-scale", help="folder for the CSVs, runs and recordings")
    p.add_argument("--stages", nargs="+", choices=list(STAGES), default=list(STAGES), help="stages to run (default: all)")
    p.add_argument("--repeats", type=int, default=5,
                   help="times each in-process stage (load, windowing, linear fit, evaluation, profile) runs; "
                        "the fastest is reported (default: 5)")
    p.add_argument("--blas-threads", type=int, default=None,
                   help="OPENBLAS_NUM_THREADS of every stage (default: OpenBLAS's own choice, every core); on a "
                        "machine that others share, 1 keeps NumPy's threads from waiting on each other")
    a = p.parse_args(argv)
    if a.repeats < 1:
        p.error("--repeats must be at least 1")
    table = run_stages(a.hours, Path(a.work), tuple(a.stages), repeats=a.repeats, blas_threads=a.blas_threads)
    print(format_table(table, a.hours))


if __name__ == "__main__":
    main()
