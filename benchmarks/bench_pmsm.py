"""Time the PMSM bench simulator: ``python benchmarks/bench_pmsm.py [hours] [repeats]``."""
import statistics
import sys
import time

from complexndm_core.data.bench import simulate_bench


def main(hours: float = 20.0, repeats: int = 3, seed: int = 0) -> list[float]:
    """Run ``simulate_bench`` ``repeats`` times (after one warm-up) and print the wall times, s."""
    simulate_bench(seed=seed, hours=1.0)                       # imports, caches
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        frame = simulate_bench(seed=seed, hours=hours)
        times.append(time.perf_counter() - start)
    rows = len(frame)
    print(f"simulate_bench(hours={hours:g}): {rows} rows ({rows / 7200:.1f} h at 2 Hz), "
          f"best {min(times):.2f} s, median {statistics.median(times):.2f} s, "
          f"{rows / min(times) / 1e3:.0f} k rows/s")
    return times


if __name__ == "__main__":
    main(*(float(a) if i == 0 else int(a) for i, a in enumerate(sys.argv[1:3])))
