"""Where a run's start error comes from: what ``f0 -> x_0 -> Re(C x_0)`` gives at k = 0 against the
measured ``y_0``, beside the model's and persistence's error at k = 1, per target, in kelvin, on
the run's training windows (its ``num_samples`` subset, at most ~2,000 evenly spaced) and test windows.

    PYTHONPATH=. python benchmarks/start_error.py RUN_DIR

With ``exact_start = project`` the k = 0 read-out is ``y_0`` to float32 rounding; with ``offset``
the read-out is shifted to ``y_0`` by construction, so the k = 0 column shows eq. 11's ``Re(C x_0)``
before the shift (how far ``f0`` alone is from ``y_0``).
"""
from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.data.frames import TARGET_COLS, gather_windows
from complexndm_core.model.network import apply_model, complex_mlp, projected_start, readout
from complexndm_core.readouts.experiment import load_run, prepare_data


def main(argv=None) -> int:
    run_dir = (argv or sys.argv[1:])[0]
    rd = load_run(run_dir)
    cfg = rd.config
    ds = prepare_data(cfg, rd.info, scales=rd.scales, frame=rd.frame)
    p = jax.tree_util.tree_map(jnp.asarray, rd.params)
    P, L = cfg.prediction_length, cfg.estimation_length
    rms = lambda e: {t: round(float(v), 3) for t, v in zip(TARGET_COLS, 100 * np.sqrt(np.mean(e ** 2, axis=0)))}
    print(f"run {run_dir}: exact_start={cfg.exact_start}, loss_weights={cfg.loss_weights}; RMSE (K) per target")
    for name, split in (("training", ds.train), ("test", ds.test)):
        starts = split.starts[:: max(1, len(split.starts) // 2000)]
        y_past, u, y = gather_windows(split.u_all, split.y_all, starts, P, L)
        y_past, u = jnp.asarray(y_past), jnp.asarray(u)
        x0 = complex_mlp(p["f0"], y_past)
        if cfg.exact_start == "project":
            x0 = projected_start(p, y_past, x0)
        y0 = np.asarray(y_past[:, -4:])
        at0 = np.asarray(readout(p, x0))
        y_hat = np.asarray(apply_model(p, y_past, u, cfg, mode="serial")[0])
        print(f"[{name}: {len(starts)} windows]")
        print(f"  k=0  Re(C x_0) - y_0          {rms(at0 - y0)}")
        print(f"       its mean (bias, K)       "
              f"{ {t: round(float(v), 3) for t, v in zip(TARGET_COLS, 100 * np.mean(at0 - y0, axis=0))} }")
        print(f"  k=1  model - y_1              {rms(y_hat[:, 0] - y[:, 0])}")
        print(f"  k=1  persistence (y_0 - y_1)  {rms(y0 - y[:, 0])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
