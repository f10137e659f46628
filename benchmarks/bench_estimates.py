"""The Train page's expected duration against the measured wall time of each preset, run as the app
runs it (``complexndm train`` started by ``jobs.JobRegistry``: load, compile, train, evaluate), in this
order, one after the other:

    COMPLEXNDM_RUNS_DIR=/tmp/est/runs python benchmarks/bench_estimates.py quick quick learn learn
    COMPLEXNDM_RUNS_DIR=/tmp/est/runs python benchmarks/bench_estimates.py quick table4

Each line: the estimate the page showed before Start (``None`` where nothing measured the shape
yet), the measured seconds from Start to the end, the compile and whether it was a cache hit. The
first run of a shape compiles cold, every later one warm (JAX's compilation cache in jax-cache
beside the runs folder; unset ``JAX_COMPILATION_CACHE_DIR`` to use it).
"""
import json
import sys
import time

from complexndm_core.training.sharding import use_compile_cache, use_cpu_cores

use_cpu_cores()
use_compile_cache()
import jax  # noqa: E402

from complexndm_core import runs  # noqa: E402
from complexndm_core.readouts.experiment import data_info_for, frame_from_info, prepare_data  # noqa: E402
from complexndm_core.model.config import Config  # noqa: E402
from complexndm_core.training import recipe  # noqa: E402
from complexndm_core.training.presets import TRAIN_PRESETS  # noqa: E402
from complexndm_core.training.estimate import estimate  # noqa: E402
from explorer import bench_jobs, jobs, launch  # noqa: E402

NAMES = {"quick": "quick", "learn": "learn", "table4": "table-iv"}
root = runs.runs_root()
info = data_info_for("synthetic", 0, 20.0)
frame = frame_from_info(info)
count = lambda c: prepare_data(c, info, frame=frame).train.num_windows
for arg in sys.argv[1:]:
    preset = TRAIN_PRESETS[NAMES[arg]]
    cfg = preset.plan(count(Config().replace(**preset.fields))).config
    steps = recipe.plan(cfg, count(cfg), "paper").total_steps
    est = estimate(cfg, steps, "synthetic", root, bench_jobs.bench_results(),
                   cache_on=bool(jax.config.jax_compilation_cache_dir), data_info=info)
    folder = root / runs.new_run_name(arg + "-")
    t0 = time.monotonic()
    rec = jobs.JobRegistry().start(folder, cfg, info)
    while not (snap := jobs.snapshot_from_run(folder)).done:      # Start to the page's "finished"
        time.sleep(0.2)
    measured = time.monotonic() - t0
    while launch.running(rec):                                    # its anatomy, saved after
        time.sleep(0.2)
    s = runs.Run(folder).summary() or {}
    print(json.dumps({"preset": arg, "estimate_s": est.total_s, "measured_s": round(measured, 1),
                      "compile_s": s.get("compile_s"), "compile_cache": s.get("compile_cache"), "steps": s.get("steps"),
                      "step_ms": s.get("step_ms"), "state": snap.state, "describe": est.describe()}), flush=True)
