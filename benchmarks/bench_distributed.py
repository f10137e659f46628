"""The training step over two processes (``jax.distributed`` on 127.0.0.1, one CPU device each)
against one process with one device, on the same total batch.

``python benchmarks/bench_distributed.py [--length 128] [--batch-sizes 256 1024] [--repeats 10]``
runs, for each batch, one process training the one-device step (``step.make_multi_step`` of one
model) and two processes training the same step split by batch over the global mesh of both
(``split="batch"``, each process filling its own half of the batch), with Table IV's
model at ``--length``; it prints the median step time of each and their ratio. Every process is
one JAX CPU device (``JAX_NUM_CPU_DEVICES=1``); XLA's threads may still use every core.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, statistics, sys, time
from complexndm_core.training import distributed, sharding
a = json.loads(sys.argv[1])
if a["processes"] > 1:
    distributed.start(distributed.Cluster(f"127.0.0.1:{a['port']}", a["processes"], a["process_id"], timeout_s=120))
import jax
from complexndm_core.speed.benchmark import random_series
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
import jax.numpy as jnp
from complexndm_core.training.stacked import init_many, smooth_qs
from complexndm_core.training.step import make_multi_step, make_optimizer
c = Config(estimation_length=a["length"], batch_size=a["batch"])
opt = make_optimizer(c, 1000)
u_all, y_all, starts = random_series(jax.random.key(1), c, c.batch_size)
params = init_many([jax.random.key(0)], [c])
state = jax.vmap(opt.init)(params)
q, active, starts = smooth_qs([c]), jnp.ones((1,), bool), starts[None]
if a["processes"] > 1:
    mesh = sharding.data_mesh(jax.devices())
    one = make_multi_step(c, opt, None, mesh=mesh, split="batch")
    rep = lambda t: sharding.replicate(jax.tree_util.tree_map(lambda x: jax.device_get(x), t), mesh)
    params, state, u_all, y_all, q, active = rep(params), rep(state), rep(u_all), rep(y_all), rep(q), rep(active)
    starts = sharding.place_starts(jax.device_get(starts), mesh, "batch")
else:
    one = make_multi_step(c, opt)
step = lambda p, s, u, y, st: one(p, s, u, y, st, q, active, None)[:3]
t0 = time.perf_counter()
params, state, m = step(params, state, u_all, y_all, starts)
jax.block_until_ready(m)
compile_s = time.perf_counter() - t0
times = []
for _ in range(a["repeats"] + 2):
    t0 = time.perf_counter()
    params, state, m = step(params, state, u_all, y_all, starts)
    jax.block_until_ready(m)
    times.append(time.perf_counter() - t0)
if jax.process_index() == 0:
    print(json.dumps({"ms": 1000 * statistics.median(times[2:]), "compile_s": compile_s,
                      "devices": jax.device_count(), "loss": float(sharding.to_host(m["loss"])[0])}))
distributed.shutdown()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(processes: int, args: dict) -> dict:
    """Median step of ``processes`` processes joined on 127.0.0.1 (process 0's report)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_NUM_CPU_DEVICES": "1"}
    port = free_port()
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, json.dumps({**args, "processes": processes,
                                                                         "process_id": i, "port": port})],
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(processes)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs):
        if p.returncode:
            raise SystemExit(f"a benchmark process failed (rc {p.returncode}): {err[-800:]}")
    return json.loads(outs[0][0].strip().splitlines()[-1])


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--length", type=int, default=128, help="estimation length L (default: 128, Table IV)")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 1024], help="total batches (default: 256 1024)")
    p.add_argument("--repeats", type=int, default=10, help="timed steps after 2 warm-up steps (default: 10)")
    a = p.parse_args(argv)
    print(f"{'batch':>6} {'1 process (ms)':>15} {'2 processes (ms)':>17} {'ratio':>6}  losses (equal to float32)")
    for batch in a.batch_sizes:
        args = {"length": a.length, "batch": batch, "repeats": a.repeats}
        one, two = run(1, args), run(2, args)
        print(f"{batch:>6} {one['ms']:>15.1f} {two['ms']:>17.1f} {two['ms'] / one['ms']:>6.2f}  "
              f"{one['loss']:.6g} / {two['loss']:.6g}", flush=True)


if __name__ == "__main__":
    main()
