"""The training step as ``loop.train`` runs it, against the same step at another git revision, in
one process, timed alternately (one call of each per round), so a change in the machine's load falls
on both; and both against the straightforward plain-JAX port (``speed.reference``).

    python benchmarks/bench_step_before_after.py --ref REV --length 128 --batch-size 1024 --repeats 15
    python benchmarks/bench_step_before_after.py --ref REV --length 128 --batch-size 2 --repeats 15

The other revision's ``complexndm_core`` (the package layout, ``training/step.py``) is exported with
``git archive`` into a temporary folder and imported under another name. Its step: the one-model
(``K = 1``) step of its ``step.make_multi_step``, placed as its ``loop.train`` placed it, one step a
call with the metrics read back (what its trainer ran). This revision's: ``speed.trainer``'s call of
steps (``step.make_steps``, ``program.steps_per_call`` steps a call), timed per step. Both in the mode
``auto`` picks here for the length and batch. Prints compile seconds and median ms a step.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import io
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from complexndm_core.training.sharding import use_cpu_cores

ROOT = Path(__file__).resolve().parent.parent
OLD = "complexndm_core_ref"


def import_revision(ref: str, where: Path):
    """``complexndm_core`` at git revision ``ref``, importable as :data:`OLD` from ``where``."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "complexndm_core"], check=True,
                         capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(where, filter="data")
    pkg = where / OLD
    (where / "complexndm_core").rename(pkg)
    for f in pkg.rglob("*.py"):
        f.write_text(f.read_text().replace("complexndm_core", OLD))
    sys.path.insert(0, str(where))
    return importlib.import_module(OLD)


def before_call(ref: str, config, mode: str, data):
    """The other revision's one-model step, placed as its trainer placed it: ``(call, compile_s)``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import_revision(ref, Path(tempfile.mkdtemp(prefix="bench-ref-")))
    o_step = importlib.import_module(f"{OLD}.training.step")
    o_loop = importlib.import_module(f"{OLD}.training.loop")
    o_shard = importlib.import_module(f"{OLD}.training.sharding")
    old_config = importlib.import_module(f"{OLD}.model.config").Config
    known = {f.name for f in dataclasses.fields(old_config)}
    newer = {k: v for k, v in config.to_dict().items() if k not in known}
    if any(v != getattr(type(config)(), k) for k, v in newer.items()):
        raise SystemExit(f"{ref} has no {', '.join(newer)}: time a config that leaves them at their defaults")
    o_config = old_config(**{k: v for k, v in config.to_dict().items() if k in known})
    opt = o_step.make_optimizer(o_config, 1000)
    mesh, split = o_shard.multi_mesh(1, config.batch_size)
    put = lambda t: o_shard.place(t, mesh, split)
    p = put(o_loop.init_many([jax.random.key(0)], [o_config]))
    s = put(jax.vmap(opt.init)(p))
    q, active = put(o_loop.smooth_qs([o_config])), put(jnp.ones((1,), bool))
    u_all, y_all, starts = data
    starts = o_shard.place_starts(starts[None], mesh, split)
    fn = o_step.make_multi_step(o_config, opt, mode, "per_model", "auto", mesh, split, None)
    t0 = time.perf_counter()
    compiled = fn.lower(p, s, u_all, y_all, starts, q, active).compile()
    st = {"p": p, "s": s}

    def call():
        st["p"], st["s"], m, ok = compiled(st["p"], st["s"], u_all, y_all, starts, q, active)
        return np.asarray(m["loss"])          # the trainer read every step's metrics back

    return call, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", required=True)
    ap.add_argument("--length", type=int, default=128)
    ap.add_argument("--batch-size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--devices", type=int, default=None, help="CPU devices (default: one per core, as the CLI)")
    a = ap.parse_args()
    use_cpu_cores(a.devices)

    import jax

    from complexndm_core.speed import benchmark as bm
    from complexndm_core.speed.reference import reference_call
    from complexndm_core.speed.trainer import trainer_call

    config = bm.bench_config(a.length, a.batch_size)
    mode = bm.resolve_mode("auto", a.length, a.batch_size)
    data = bm.random_series(jax.random.fold_in(jax.random.key(0), 1), config, a.batch_size)
    before, before_s = before_call(a.ref, config, mode, data)
    after = trainer_call(config.replace(mode=mode), key=jax.random.key(0))
    ref, ref_s = reference_call(config, jax.random.key(0))
    print(f"compile: before {before_s:.1f} s, after {after.compile_s:.1f} s, plain-JAX port {ref_s:.1f} s; "
          f"after runs {after.n} steps a call", flush=True)
    ms = bm.time_alternately({"before": before, "after": after.call, "port": ref}, a.repeats, {"after": after.n})
    print(f"L = {a.length}, batch {a.batch_size}, mode {mode}, {jax.local_device_count()} device(s), {a.repeats} rounds "
          f"(median ms a step, min-max):")
    for n, v in ms.items():
        r, p = bm.ratio_stats(v, ms["before"]), bm.ratio_stats(ms["port"], v)
        print(f"  {n:8s} {statistics.median(v):9.3f}  ({min(v):.3f}-{max(v):.3f})  ratio to before {r['ratio']:.3f} "
              f"(paired {r['ratio_paired']:.3f}); the port over it {p['ratio']:.2f} x (paired {p['ratio_paired']:.2f})")


if __name__ == "__main__":
    main()
