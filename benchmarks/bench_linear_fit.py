"""The linear baseline's normal equations, two ways, at the fit's size (1,024 windows of L = 128):
``python benchmarks/bench_linear_fit.py [--repeats 5]``; run it with ``OPENBLAS_NUM_THREADS=1`` and
``=2`` to see what BLAS's threads cost on a busy machine.

* ``design matrix``: :func:`baselines.linear_features` of each chunk of 256 windows, ``x^T x`` and
  ``x^T y`` of the ``(256 L, 157)`` block (the fit before :func:`baselines.normal_equations`);
* ``blocks``: :func:`baselines.normal_equations` of the same chunks.

Random EWMAs and targets over 160,000 rows (185 h at the model's 4 s steps); the fastest of
``repeats`` and the slowest are printed, with the largest difference between the two results.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from complexndm_core.data import baselines

P, L, WINDOWS, CHUNK, ROWS = 8, 128, 1024, 256, 160_000


def design_matrix(e_all, y_all, starts):
    xtx = xty = 0.0
    for i in range(0, len(starts), CHUNK):
        s = starts[i:i + CHUNK]
        x = baselines.linear_features(e_all, y_all, s, P, L).reshape(len(s) * L, -1)
        y = np.asarray(y_all, np.float64)[(s[:, None] + P + np.arange(L)).reshape(-1)]
        xtx, xty = xtx + x.T @ x, xty + x.T @ y
    return xtx, xty


def blocks(e_all, y_all, starts):
    parts = [baselines.normal_equations(e_all, y_all, starts[i:i + CHUNK], P, L)
             for i in range(0, len(starts), CHUNK)]
    return sum(p[0] for p in parts), sum(p[1] for p in parts)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    rng = np.random.default_rng(0)
    e_all = rng.normal(size=(ROWS, 10 * len(baselines.SPANS)))
    y_all = rng.normal(size=(ROWS, 4)).astype(np.float32)
    starts = np.sort(rng.choice(ROWS - P - L, WINDOWS, replace=False)).astype(np.int64)
    results = {}
    for name, fn in (("design matrix", design_matrix), ("blocks", blocks)):
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            results[name] = fn(e_all, y_all, starts)
            times.append(time.perf_counter() - t0)
        print(f"{name:<14} fastest {min(times):6.3f} s   slowest {max(times):6.3f} s   ({a.repeats} runs)")
    (a1, b1), (a2, b2) = results.values()
    print(f"largest relative difference: x^T x {np.max(np.abs(a1 - a2)) / np.max(np.abs(a1)):.1e}, "
          f"x^T y {np.max(np.abs(b1 - b2)) / np.max(np.abs(b1)):.1e}")


if __name__ == "__main__":
    main()
