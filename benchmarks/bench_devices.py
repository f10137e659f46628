"""One JAX device against one per CPU core, and the K-model step's ``vmap`` against ``map``.

``python benchmarks/bench_devices.py [--length 128] [--batch-size 1024] [--ks 1 8] [--repeats 10]
[--rounds 2]`` runs each setting in its own subprocess (the device count is fixed when JAX starts),
alternating the settings for ``--rounds`` rounds so that a busy machine slows all of them alike, and
prints the median step time of each round:

* the single-model training step as ``loop.train`` runs it (``speed.trainer``), in ``auto`` mode, on one device
  (``JAX_NUM_CPU_DEVICES=1``) and on one device per core (``sharding.use_cpu_cores``);
* the K-model step of ``train.train_many`` for each K, with ``vmap`` and with ``map`` batching,
  on the same two device settings;
* the floor of the split step: one process per core, each pinned to its core before JAX starts (so
  one device, whose kernels XLA does not split over threads), training on its share of the batch
  (``batch / cores`` windows). The processes take each step together (each waits for a line from
  this script before its next step, and the time between is not counted), and the floor of a step is
  the time of the slowest core in it: a synchronous data-parallel step over these cores, less the
  exchange of gradients, takes at least this long.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys
from complexndm_core.training.sharding import use_cpu_cores
use_cpu_cores()
import jax
from complexndm_core.speed.benchmark import Case, bench_case, bench_config, time_multi_step
from complexndm_core.model.recurrence import resolve_mode
a = json.loads(sys.argv[1])
key = jax.random.key(0)
mode = resolve_mode("auto", a["length"], a["batch"])
if a["what"] == "single":
    rec = bench_case(Case(a["length"], mode, a["batch"], a["repeats"]), key=key, forward=False)
    out = {"step_ms": rec["step_ms"], "devices": rec["devices"]}
else:
    cfg = bench_config(a["length"], a["batch"]).replace(mode=mode)
    rec = time_multi_step(cfg, a["k"], repeats=a["repeats"], key=key, batching=a["batching"])
    out = {"step_ms": rec["step_ms"], "devices": rec["devices"]}
print(json.dumps(out))
"""

SHARE_CHILD = r"""
import json, os, sys
a = json.loads(sys.argv[1])
os.sched_setaffinity(0, {a["core"]})           # before JAX starts: one core, one device
import jax
from complexndm_core.speed.benchmark import bench_config, time_calls
from complexndm_core.speed.trainer import trainer_call
from complexndm_core.model.recurrence import resolve_mode
cfg = bench_config(a["length"], a["batch"])
step = trainer_call(cfg.replace(mode=resolve_mode("auto", a["length"], a["batch"])), key=jax.random.key(0))
time_calls(lambda: step.call(1), 2)
print("ready", flush=True)
for line in sys.stdin:                         # one step per "go", so every core steps together
    if line.strip() != "go":
        break
    print(1e3 * time_calls(lambda: step.call(1), 1)[0], flush=True)
"""


def child_env() -> dict:
    """This process's environment without the device-count settings, which each child chooses."""
    return {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}


def run_child(args: dict, one_device: bool) -> dict:
    env = child_env()
    if one_device:
        env["JAX_NUM_CPU_DEVICES"] = "1"
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(args)], capture_output=True, text=True,
                       cwd=ROOT, env=env)
    if r.returncode:
        raise SystemExit(f"benchmark child failed: {r.stderr.strip().splitlines()[-1]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def run_shares(args: dict, cores: list[int]) -> dict:
    """One pinned process per core, each on ``args["batch"]`` windows, taking ``args["repeats"]``
    steps together: ``{"step_ms": median over steps of the slowest core's time, "core_ms": [median
    of each core]}``."""
    env = child_env()
    procs = [subprocess.Popen([sys.executable, "-c", SHARE_CHILD, json.dumps({**args, "core": c})],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, cwd=ROOT, env=env) for c in cores]

    def failed(proc):
        proc.kill()
        raise SystemExit(f"benchmark child failed: {(proc.communicate()[1].strip().splitlines() or ['no output'])[-1]}")

    for proc in procs:
        if proc.stdout.readline().strip() != "ready":
            failed(proc)
    times: list[list[float]] = [[] for _ in procs]
    for _ in range(args["repeats"]):
        for proc in procs:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        for proc, row in zip(procs, times):
            line = proc.stdout.readline()
            if not line:
                failed(proc)
            row.append(float(line))
    for proc in procs:
        proc.communicate("end\n")
    slowest = [max(step) for step in zip(*times)]
    return {"step_ms": statistics.median(slowest), "core_ms": [statistics.median(row) for row in times]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--length", type=int, default=128)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--ks", type=int, nargs="*", default=[1, 8])
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    a = p.parse_args(argv)
    base = {"length": a.length, "batch": a.batch_size, "repeats": a.repeats}
    settings = [("single", None, None)] + [("multi", k, b) for k in a.ks for b in ("vmap", "map")]
    print(f"L = {a.length}, batch {a.batch_size}, {a.repeats} timed steps; median ms per round")
    cells = [(what, k, batching, one) for what, k, batching in settings for one in (True, False)]
    times = {c: [] for c in cells}
    devices = {}
    cores = sorted(os.sched_getaffinity(0))
    share = a.batch_size // len(cores)
    shares: list[dict] = []
    for r in range(a.rounds):                  # alternate, so a busy spell slows every setting alike
        for c in cells:
            what, k, batching, one = c
            rec = run_child({**base, "what": what, "k": k, "batching": batching}, one)
            times[c].append(rec["step_ms"])
            devices[c] = rec["devices"]
        if len(cores) > 1:
            shares.append(run_shares({**base, "batch": share}, cores))
        print(f"round {r + 1}/{a.rounds} done", file=sys.stderr, flush=True)

    def line(c) -> str:
        what, k, batching, one = c
        name = "one model" if what == "single" else f"K={k} {batching}"
        setting = "1 device" if one else f"per-core devices (used {devices[c]})"
        return f"{name:14s} {setting:28s} " + "  ".join(f"{t:8.1f}" for t in times[c])

    for c in cells[:2]:
        print(line(c), flush=True)
    if shares:
        print(f"{'one model':14s} {f'floor: cores alone, {share} each':28s} "
              + "  ".join(f"{r['step_ms']:8.1f}" for r in shares)
              + "   (slowest core per step; per core: "
              + ", ".join("/".join(f"{t:.1f}" for t in r["core_ms"]) for r in shares) + ")", flush=True)
    for c in cells[2:]:
        print(line(c), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
