"""The Train page's expected duration against the measured time of each preset, run as the app runs
it: ``complexndm train`` with the preset's fields, a process of its own, in the order given, in one
runs folder (``$COMPLEXNDM_RUNS_DIR``; empty for the fresh-folder case):

    COMPLEXNDM_RUNS_DIR=/tmp/est/runs python benchmarks/bench_estimates.py quick learn quick learn

Each line: the estimate the page shows before Start (``training.estimate``: from the runs already in
the folder, else from the measured table shipped with the code), the measured seconds from the
process's start to the run's end (its status ``finished``; the anatomy the command saves after that
is reported apart), and the estimate's parts. The first run of a shape compiles cold, every later one
warm (JAX's compilation cache in jax-cache beside the runs folder).
"""
import json
import os
import re
import subprocess
import sys
import time

from complexndm_core import runs
from complexndm_core.readouts.experiment import data_info_for, frame_from_info, prepare_data
from complexndm_core.training import estimate as core, recipe
from explorer import bench_jobs, jobs

NAMES = {"quick": jobs.QUICK_PRESET, "learn": jobs.LEARN_PRESET, "table4": jobs.TABLE_IV_PRESET}
FLAGS = {"quick": ["--epochs", "3", "--num-samples", "10000", "--estimation-length", "64"], "learn": [],
         "table4": ["--recipe", "paper"]}
root = runs.runs_root()
info = data_info_for("synthetic", 0, 20.0)
frame = frame_from_info(info)
count = lambda c: prepare_data(c, info, frame=frame).train.num_windows
for arg in sys.argv[1:]:
    cfg = jobs.preset_config(NAMES[arg], count)
    steps = recipe.plan(cfg, count(cfg), "paper").total_steps
    est = core.estimate(cfg, steps, "synthetic", root, bench_jobs.bench_results(), cache_on=True, data_info=info)
    out = root / runs.new_run_name(arg + "-")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "train", "--out", str(out), "--no-progress",
                        *FLAGS[arg]], env=env, capture_output=True, text=True)
    total = time.perf_counter() - t0
    anatomy = re.search(r"anatomy: \S+ in ([\d.]+) s", r.stderr)
    anatomy_s = float(anatomy.group(1)) if anatomy else 0.0
    s = runs.Run(out).summary() or {}
    measured = total - anatomy_s
    print(json.dumps({"preset": arg, "estimate_s": est.total_s, "measured_s": round(measured, 1),
                      "off_by": None if est.total_s is None else round(est.total_s / measured - 1, 3),
                      "anatomy_s": anatomy_s, "command_s": round(total, 1), "compile_s": s.get("compile_s"),
                      "compile_cache": s.get("compile_cache"), "steps": s.get("steps"), "step_ms": s.get("step_ms"),
                      "rc": r.returncode, "describe": est.describe(markdown=False)}), flush=True)
