"""Time the Train a grid page's class preset end to end, as the page runs it: Table II's three phases
on the rings [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, in both regimes (prior, then learn), budget
default, one background job (``explorer.grid_jobs.GridJob``), the bench simulated first.

    flock /tmp/heavy.lock .venv/bin/python benchmarks/grid_class.py --out /tmp/grid-class

Prints every chunk (models, steps, compile, training, wall) and the total, and the test RMSE of
every model against persistence.
"""
import argparse
import time
from pathlib import Path

from complexndm_core import runs, sweeps
from complexndm_core.experiment import data_info_for, prepare_data
from explorer import grid_jobs

CLASS_PHASES, CLASS_RINGS, CLASS_QS, CLASS_SEEDS = sweeps.PHASES_PI, ((0.9, 1.0), (0.0, 0.5)), (0.1,), 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/grid-class", help="grid folder (replaced)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    info = data_info_for("synthetic")
    base = sweeps.data_config("default")
    dataset = prepare_data(base, info)
    cells = grid_jobs.grid_cells(CLASS_PHASES, CLASS_RINGS, CLASS_QS)
    folder = runs.claim_run(Path(args.out), overwrite=True)
    job = grid_jobs.GridJob(folder, base, cells, range(CLASS_SEEDS), info, budget="default",
                            regimes=grid_jobs.CLASS_REGIMES, dataset=dataset).start()
    job.join()
    wall = time.perf_counter() - t0
    res = runs.read_json(folder / "results.json")
    print(f"{job.snapshot().state}: {len(res['models'])} models, wall {wall:.0f} s with the data "
          f"(job {res['wall_s']:.0f} s)")
    for c in res["chunks"]:
        print(f"  {c['regime']}: {c['models']} models x {c['steps']} steps: compile {c['compile_s']:.1f} s, "
              f"training {c['train_s']:.1f} s ({1e3 * c['train_s'] / c['steps']:.1f} ms a step), wall {c['wall_s']:.1f} s")
    for m in res["models"]:
        print(f"  {m['regime']} seed {m['seed']} {m['phase_pi']:g}π [{m['r_min']:g}, {m['r_max']:g}]: "
              f"{m['test_rmse_K']:.2f} K ({m['persistence_ratio']:.2f}x persistence), "
              f"{100 * m['drift']['in_wedge']:.0f} % in the wedge")


if __name__ == "__main__":
    main()
