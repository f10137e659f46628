"""Test RMSE of short trainings against persistence and the linear baseline, one run per spec:
the measurements that complexndm_core.training.recipe's rule is fitted to. Prints one JSON line per run.
Unless a spec sets them: L = 128, every training window, scale_fu_init on. With ``--learn`` a spec
holds only what a user would set (``Config()`` for the rest) and the run trains the learn recipe's
plan for it, exactly as ``complexndm train`` does (``epochs=3,num_samples=20000`` is the README's
example, an empty spec ``-`` the CLI with no flags).

    PYTHONPATH=. python benchmarks/learn_grid.py --runs epochs=3,batch_size=16,peak_lr=1e-2 \
        epochs=3,batch_size=64,peak_lr=3e-2 [--bench-seed 1 --other-motor | --motor-seed 3]
    PYTHONPATH=. python benchmarks/learn_grid.py --learn --runs - epochs=10 epochs=3,num_samples=20000
    PYTHONPATH=. python benchmarks/learn_grid.py --learn --runs \
        epochs=3,num_samples=20000,exact_start=off,loss_weights=equal \
        epochs=3,num_samples=20000,exact_start=offset,loss_weights=persistence

Each line also has the RMSE per target of the model and both baselines (``per_target``), the RMSE at
the window's first step (``first_step``, k = 1, from ``summary.json``'s by-step block) and the
parameter count. A spec that names a field keeps it as given, so ``exact_start=off`` measures the
learn recipe without the exact start it would choose.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from complexndm_core.data.bench import BenchParams, simulate_bench
from complexndm_core.data.motors import OTHER_MOTOR, tuning_motor
from complexndm_core.model.config import Config
from complexndm_core.readouts.experiment import prepare_data
from complexndm_core.training import recipe
from complexndm_core.training.loop import train


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", nargs="+", required=True,
                   help="comma-separated Config fields, e.g. epochs=3,batch_size=64,peak_lr=1e-2")
    p.add_argument("--bench-seed", type=int, default=0)
    p.add_argument("--other-motor", action="store_true")
    p.add_argument("--motor-seed", type=int, default=0,
                   help="a tuning motor of the family (data.motors.TUNING_MOTORS; a check motor is refused)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--learn", action="store_true", help="train the learn recipe's plan for each spec")
    a = p.parse_args(argv)
    if a.other_motor and a.motor_seed:
        p.error("--other-motor and --motor-seed name two motors")
    try:
        params = BenchParams(**OTHER_MOTOR) if a.other_motor else tuning_motor(a.motor_seed)
    except ValueError as err:
        p.error(str(err))
    frame = simulate_bench(seed=a.bench_seed, hours=20.0, params=params)
    info = {"source": "synthetic", "bench_seed": a.bench_seed, "bench_hours": 20.0, "motor_seed": a.motor_seed}
    for spec in a.runs:
        fields = {k: type(getattr(Config(), k))(v) if k != "scale_fu_init" else v == "1"
                  for k, v in (kv.split("=") for kv in spec.split(",") if spec != "-")}
        base = Config(seed=a.seed) if a.learn else Config(estimation_length=128, scale_fu_init=True,
                                                           num_samples=0, seed=a.seed)
        cfg = base.replace(**fields)
        ds = prepare_data(cfg, info, frame=frame)
        if a.learn:
            cfg = recipe.plan(cfg, ds.train.num_windows, "learn", user_set=set(fields) | {"seed"}).config
        t0 = time.perf_counter()
        res = train(cfg, ds, progress=False)
        s = res.summary
        pers = s["baselines"]["persistence"]["test_rmse_K"]
        per_target = lambda m: {t: round(v["rmse_K"], 3) for t, v in m["per_target"].items()}
        first = {name: {t: round(v[0], 3) for t, v in by_target.items()}
                 for name, by_target in s["by_step"]["rmse_K"].items()}        # k = 1
        print(json.dumps({"spec": spec, "bench_seed": a.bench_seed, "other": a.other_motor,
                          "motor_seed": a.motor_seed, "seed": a.seed,
                          "plan": {"epochs": cfg.epochs, "batch": cfg.batch_size, "peak_lr": cfg.peak_lr,
                                   "short_epochs": cfg.short_epochs, "eigen_lr_scale": cfg.eigen_lr_scale,
                                   "L": cfg.estimation_length, "exact_start": cfg.exact_start,
                                   "loss_weights": cfg.loss_weights},
                          "n_params": s["n_params"],
                          "steps": s["steps"], "wall_s": round(time.perf_counter() - t0, 1),
                          "step_ms": round(s["step_ms"], 2), "test": round(s["test_rmse_K"], 3),
                          "pers": round(pers, 3), "ratio": round(s["test_rmse_K"] / pers, 3),
                          "linear": round(s["baselines"]["linear"]["test_rmse_K"], 3),
                          "per_target": {"model": per_target(s),
                                         **{b: per_target(m) for b, m in s["baselines"].items()}},
                          "first_step": first,
                          "val": [round(h["val_rmse_K"], 3) for h in res.history]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
