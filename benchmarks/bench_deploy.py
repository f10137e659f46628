"""Time ``complexndm export`` on a run and print what its verification and latency measured:
``python benchmarks/bench_deploy.py RUN [--out DIR]``.

For each format (onnx, stablehlo) it runs the command as a user does (a new process, the compilation
cache beside the runs folder as it is) and prints its wall time, the largest difference of the exported
files from the JAX observer and of the JAX observer from the windowed model over the run's test
profiles, and the median and 99th-percentile latency of one update in the file's runtime and in jitted
JAX, from the ``model.json`` it wrote. docs/deploy.md records the numbers.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run")
    p.add_argument("--out", default=None, help="folder for the exports (default: a temporary one)")
    a = p.parse_args(argv)
    out = Path(a.out or tempfile.mkdtemp(prefix="bench-deploy-"))
    for fmt in ("onnx", "stablehlo"):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "export", a.run, "--format", fmt, "--out",
                            str(out / fmt)], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(f"{fmt}: exit {r.returncode}: {r.stderr.strip().splitlines()[-1]}")
            continue
        m = json.loads((out / fmt / "model.json").read_text())
        v, lat = m["verification"], m["latency"]
        print(f"{fmt}: complexndm export {wall:.1f} s wall ({m['export_s']:.1f} s inside, verification "
              f"{v['seconds']:.1f} s); exported vs JAX observer {v['max_diff_K']:.2e} K (profile {v['profile']}, "
              f"step {v['step']}); JAX observer vs windowed model {v['windowed_max_diff_K']:.2e} K; state "
              f"{m['state_size']}; {m['flops_per_update']:,} FLOPs; "
              + "; ".join(f"{k} median {t['median_us']:.1f} us p99 {t['p99_us']:.1f} us" for k, t in lat.items())
              + f"; {m['realtime_factor']:,.0f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
