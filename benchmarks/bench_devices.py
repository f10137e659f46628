"""One JAX device against one per CPU core, and the K-model step's ``vmap`` against ``map``.

``python benchmarks/bench_devices.py [--length 128] [--batch-size 1024] [--ks 1 8] [--repeats 10]
[--rounds 2]`` runs each setting in its own subprocess (the device count is fixed when JAX starts),
alternating the settings for ``--rounds`` rounds so that a busy machine slows all of them alike, and
prints the median step time of each round:

* the single-model training step as ``train.train`` runs it, in ``auto`` mode, on one device
  (``JAX_NUM_CPU_DEVICES=1``) and on one device per core (``sharding.use_cpu_cores``);
* the K-model step of ``multi.train_many`` for each K, with ``vmap`` and with ``map`` batching,
  on the same two device settings.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys
from complexndm_core.sharding import use_cpu_cores
use_cpu_cores()
import jax
from complexndm_core import multi
from complexndm_core.benchmark import Case, bench_case, bench_config
from complexndm_core.recurrence import resolve_mode
a = json.loads(sys.argv[1])
key = jax.random.key(0)
mode = resolve_mode("auto", a["length"])
if a["what"] == "single":
    rec = bench_case(Case(a["length"], mode, a["batch"], a["repeats"]), key=key, forward=False)
    out = {"step_ms": rec["step_ms"], "devices": rec["devices"]}
else:
    cfg = bench_config(a["length"], a["batch"]).replace(mode=mode)
    rec = multi.time_multi_step(cfg, a["k"], repeats=a["repeats"], key=key, batching=a["batching"])
    out = {"step_ms": rec["step_ms"], "devices": rec["devices"]}
print(json.dumps(out))
"""


def run_child(args: dict, one_device: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    if one_device:
        env["JAX_NUM_CPU_DEVICES"] = "1"
    r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(args)], capture_output=True, text=True,
                       cwd=ROOT, env=env)
    if r.returncode:
        raise SystemExit(f"benchmark child failed: {r.stderr.strip().splitlines()[-1]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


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
    for r in range(a.rounds):                  # alternate, so a busy spell slows every setting alike
        for c in cells:
            what, k, batching, one = c
            rec = run_child({**base, "what": what, "k": k, "batching": batching}, one)
            times[c].append(rec["step_ms"])
            devices[c] = rec["devices"]
        print(f"round {r + 1}/{a.rounds} done", file=sys.stderr, flush=True)
    for c in cells:
        what, k, batching, one = c
        name = "one model" if what == "single" else f"K={k} {batching}"
        setting = "1 device" if one else f"per-core devices (used {devices[c]})"
        print(f"{name:14s} {setting:28s} " + "  ".join(f"{t:8.1f}" for t in times[c]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
