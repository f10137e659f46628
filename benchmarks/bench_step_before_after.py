"""The training step as ``train.train`` runs it, against the same step at another git revision, in
one process, timed alternately (one step of each per round), so a change in the machine's load falls
on both.

    python benchmarks/bench_step_before_after.py --ref main --length 128 --batch-size 1024 --repeats 15
    python benchmarks/bench_step_before_after.py --ref main --after-fields exact_start=offset,loss_weights=persistence

The other revision's ``complexndm_core`` is exported with ``git archive`` into a temporary folder and
imported under another name. Its step: ``sharding.auto_train_step`` where that exists (what its
``train.train`` ran), else ``step.auto_train_step``. This revision's: the K = 1 step of
``step.make_multi_step``, placed as ``train.train_many`` places it (what ``train.train`` runs now),
and ``step.auto_train_step`` (the one-model step). Prints compile seconds and median step ms.
"""
from __future__ import annotations

import argparse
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


def _ready(step, params, opt_state, args):
    """``(call, compile_s)``: ``step`` compiled on ``args`` and a zero-argument call that advances it."""
    t0 = time.perf_counter()
    compiled = step.lower(params, opt_state, *args).compile()
    compile_s = time.perf_counter() - t0
    st = {"p": params, "s": opt_state}

    def call():
        out = compiled(st["p"], st["s"], *args)
        st["p"], st["s"] = out[0], out[1]
        return out[2]

    return call, compile_s


def _config_for(old_config, config):
    """``config`` as the other revision's Config: fields it lacks must be at this revision's defaults."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(old_config)}
    new = {k: v for k, v in config.to_dict().items() if k not in known}
    defaults = type(config)().to_dict()
    changed = sorted(k for k, v in new.items() if v != defaults[k])
    if changed:
        raise SystemExit(f"the other revision has no {', '.join(changed)}; leave them at their defaults")
    return old_config(**{k: v for k, v in config.to_dict().items() if k in known})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="main")
    ap.add_argument("--length", type=int, default=128)
    ap.add_argument("--batch-size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--devices", type=int, default=None, help="CPU devices (default: one per core, as the CLI)")
    ap.add_argument("--after-fields", default="",
                    help="Config fields of this revision's steps, e.g. exact_start=offset,loss_weights=persistence "
                         "(persistence weights are timed with weights of one: the cost does not depend on them)")
    a = ap.parse_args()
    use_cpu_cores(a.devices)

    import jax
    import jax.numpy as jnp

    from complexndm_core.model import network as model
    from complexndm_core.speed import benchmark as bm
    from complexndm_core.training import loop as train, sharding, step

    old = import_revision(a.ref, Path(tempfile.mkdtemp(prefix="bench-ref-")))
    old_train = importlib.import_module(f"{OLD}.train")
    old_sharding = importlib.import_module(f"{OLD}.sharding")
    old_model = importlib.import_module(f"{OLD}.model")
    old_auto = getattr(old_sharding, "auto_train_step", None) or importlib.import_module(f"{OLD}.step").auto_train_step
    old_opt = getattr(old_train, "make_optimizer", None) or importlib.import_module(f"{OLD}.step").make_optimizer
    base = bm.bench_config(a.length, a.batch_size)
    after = dict(kv.split("=") for kv in a.after_fields.split(",") if kv)
    config = base.replace(**after)
    weights = jnp.ones((config.n_targets,), jnp.float32) if config.loss_weights == "persistence" else None
    mode = step.resolve_mode(config.mode, a.length)
    key = jax.random.key(0)
    u_all, y_all, starts = bm.random_series(jax.random.fold_in(key, 1), config, a.batch_size)

    def one_model(auto, opt_fn, init, cfg, **kw):
        opt = opt_fn(cfg, 1000)
        fn, mesh = auto(cfg, opt, mode, a.batch_size, **kw)
        p = init(key, cfg)
        s = opt.init(p)
        args = (u_all, y_all, starts)
        if mesh is not None:
            p, s = sharding.replicate(p, mesh), sharding.replicate(s, mesh)
            args = (sharding.replicate(u_all, mesh), sharding.replicate(y_all, mesh), sharding.shard_batch(starts, mesh))
        return _ready(fn, p, s, args)

    def as_train_runs():
        opt = step.make_optimizer(config, 1000)
        mesh, split = sharding.multi_mesh(1, a.batch_size)
        put = lambda t: sharding.place(t, mesh, split)
        p = put(train.init_many([key], [config]))
        s = put(jax.vmap(opt.init)(train.init_many([key], [config])))
        q, active = put(train.smooth_qs([config])), put(jnp.ones((1,), bool))
        fn = step.make_multi_step(config, opt, mode, "per_model", "auto", mesh, split, weights)
        return _ready(fn, p, s, (u_all, y_all, sharding.place_starts(starts[None], mesh, split), q, active))

    built = {}
    for name, make in (("before: train's step", lambda: one_model(old_auto, old_opt, old_model.init_params,
                                                                        _config_for(old.Config, base))),
                       ("after: train's step (K = 1)", as_train_runs),
                       ("after: step.auto_train_step", lambda: one_model(step.auto_train_step, step.make_optimizer,
                                                                         model.init_params, config, weights=weights))):
        built[name] = make()
        print(f"{name}: compile {built[name][1]:.1f} s", flush=True)
    ms = bm.time_alternately({n: c for n, (c, _) in built.items()}, a.repeats)
    print(f"L = {a.length}, batch {a.batch_size}, mode {mode}, {jax.local_device_count()} device(s), "
          f"after: {a.after_fields or 'Config() fields'}, "
          f"{a.repeats} rounds (median ms, min-max):")
    before = ms["before: train's step"]
    for n, v in ms.items():
        r = bm.ratio_stats(v, before)
        print(f"  {n:30s} {statistics.median(v):8.1f}  ({min(v):.1f}-{max(v):.1f})  "
              f"ratio to before {r['ratio']:.3f} (paired {r['ratio_paired']:.3f})")


if __name__ == "__main__":
    main()
