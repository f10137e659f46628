"""Time model surgery: ``python benchmarks/bench_surgery.py [RUN] [--repeats N]``.

With a run folder, its best parameters on its own data; without one, a freshly initialised
``Config()`` model (16 modes, Table IV) on the built-in bench (the shapes are what count). Printed:

* edit + estimate, first:  ``surgery.apply_edits`` then ``diagnostics.estimate_profile`` over the
  whole test profile 65, the first call of the process (compiling both);
* edit + estimate, cached: the same for ``repeats`` other edits (a new mode removed and one moved each
  time, as a user moving the sliders), median and max: the time the Model surgery page waits;
* ablation curve, first and cached: ``surgery.ablation_curve`` on the test windows, every
  ``k = 0 .. n_unique`` in one vmapped evaluation, compile included in the first.
"""
import argparse
import statistics
import time

import jax
import numpy as np

from complexndm_core.data.bench import simulate_bench
from complexndm_core.data.frames import profile_arrays
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
from complexndm_core.readouts import surgery
from complexndm_core.readouts.diagnostics import estimate_profile
from complexndm_core.readouts.experiment import data_info_for, load_run, prepare_data


def _block(est):
    return float(np.nansum(est.y_hat))        # reads the result back: the work is done


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run", nargs="?", default=None)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--profile", type=int, default=65)
    a = p.parse_args(argv)
    if a.run:
        loaded = load_run(a.run)
        config, params, frame, info, scales = loaded.config, loaded.params, loaded.frame, loaded.info, loaded.scales
    else:
        config = Config()
        info = data_info_for("synthetic", 0, 20.0)
        frame = simulate_bench(seed=0, hours=20.0)
        params = init_params(jax.random.key(0), config)
        scales = None
    data = prepare_data(config.replace(num_samples=1), info, scales=scales, frame=frame)
    u, y = profile_arrays(frame, a.profile, data.scales, config.downsample)
    n = config.n_unique
    print(f"{config.n_state} states ({n} modes), profile {a.profile}: {len(u)} steps; "
          f"{data.test.num_windows} test windows of L = {config.estimation_length}; "
          f"{jax.devices()[0].platform} x {len(jax.devices())}")

    t0 = time.perf_counter()
    _block(estimate_profile(surgery.apply_edits(params, ["remove 0"]), config, u, y))
    first = time.perf_counter() - t0
    times = []
    for i in range(a.repeats):
        edits = [f"remove {(i + 1) % n}", f"move {(i + 2) % n} {0.9 + 0.004 * i!r} {0.01 + 0.01 * i!r}"]
        t0 = time.perf_counter()
        _block(estimate_profile(surgery.apply_edits(params, edits), config, u, y))
        times.append(time.perf_counter() - t0)
    print(f"edit + estimate, first (compiles): {1000 * first:8.1f} ms")
    print(f"edit + estimate, cached:           {1000 * statistics.median(times):8.1f} ms median, "
          f"{1000 * max(times):.1f} ms max of {a.repeats}")

    for label in ("first (compiles)", "cached"):
        t0 = time.perf_counter()
        abl = surgery.ablation_curve(params, data.test, config)
        print(f"ablation curve, {label + ':':<17} {time.perf_counter() - t0:8.2f} s  "
              f"({n + 1} reduced models; all modes {abl.rmse_all_K[-1]:.3f} K)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
