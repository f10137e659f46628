"""Small measurements of the speed benchmark: wall times (alone and alternated), the device's matmul
rate, a step's floating-point operations (counted by XLA and by hand), its memory, and random data
of the right shape (timings do not depend on values)."""
from __future__ import annotations

import resource
import statistics
import sys
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.data.frames import Dataset, Split
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params

WARMUP = 2                                        # untimed calls after compilation


@dataclass
class Budget:
    """Wall-clock budget of a run: ``seconds`` (``None``: no limit) counted from ``start``."""
    seconds: float | None
    start: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def allows(self, estimate_s: float) -> bool:
        """Whether a piece of work estimated at ``estimate_s`` seconds still fits."""
        return self.seconds is None or self.elapsed() + estimate_s <= self.seconds


def bench_config(length: int, batch_size: int = 1024, base: Config | None = None) -> Config:
    """Table IV's model (``Config()``) at estimation length ``length`` and ``batch_size``."""
    return (base or Config()).replace(estimation_length=int(length), batch_size=int(batch_size))


def random_series(key: jax.Array, config: Config, n_windows: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Random normalised series and window starts of the right shape for ``config``.

    Returns ``u_all (T, n_inputs)``, ``y_all (T, n_targets)`` uniform in [0, 1) (the range of the
    normalised bench data) and ``starts (n_windows,)`` int32, with ``T = 2 (P + L) + n_windows``.
    """
    k_u, k_y, k_s = jax.random.split(key, 3)
    span = config.prediction_length + config.estimation_length
    t = 2 * span + n_windows
    u_all = jax.random.uniform(k_u, (t, config.n_inputs), jnp.float32)
    y_all = jax.random.uniform(k_y, (t, config.n_targets), jnp.float32)
    starts = jax.random.randint(k_s, (n_windows,), 0, t - span, jnp.int32)
    return u_all, y_all, starts


def random_dataset(key: jax.Array, config: Config, n_windows: int) -> Dataset:
    """:func:`random_series` as a :class:`~complexndm_core.data.frames.Dataset` whose three splits
    are the same ``n_windows`` windows, for the trainer's own plan and programs."""
    u_all, y_all, starts = (np.asarray(a) for a in random_series(key, config, n_windows))
    split = Split(u_all, y_all, starts.astype(np.int64), np.zeros_like(starts, np.int64), {0: (0, len(u_all))})
    return Dataset(split, split, split, {}, config.prediction_length, config.estimation_length, ())


def time_calls(call, n: int) -> list[float]:
    """Wall times (s) of ``n`` calls of ``call()``, each waited for with ``jax.block_until_ready``."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return times


def time_alternately(calls: dict, repeats: int, steps: dict | None = None) -> dict[str, list[float]]:
    """Wall times (ms) of ``repeats`` rounds of every call in ``calls`` (``{name: call}``), one of
    each per round after ``WARMUP`` untimed calls each, so that a change in the machine's load falls
    on all of them alike: ``{name: [ms, ...]}``, each divided by the steps the call runs
    (``steps[name]``, default 1), so that calls of several steps compare per step."""
    for call in calls.values():
        time_calls(call, WARMUP)
    steps = steps or {}
    out: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            out[name].append(1e3 * time_calls(call, 1)[0] / steps.get(name, 1))
    return out


def ratio_stats(num: list[float], den: list[float]) -> dict:
    """``{"ratio": median(num) / median(den), "ratio_paired": median of num[i] / den[i]}``."""
    return {"ratio": statistics.median(num) / statistics.median(den),
            "ratio_paired": statistics.median(a / b for a, b in zip(num, den))}


def matmul_gflops(n: int = 2048, repeats: int = 10, key: jax.Array | None = None) -> dict:
    """The device's float32 matmul rate: median time of a jitted ``(n, n) @ (n, n)``, as GFLOP/s
    (``2 n^3`` operations per matmul)."""
    key = jax.random.key(0) if key is None else key
    ka, kb = jax.random.split(key)
    a = jax.random.normal(ka, (n, n), jnp.float32)
    b = jax.random.normal(kb, (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    jax.block_until_ready(f(a, b))
    med = statistics.median(time_calls(lambda: f(a, b), repeats))
    return {"n": n, "median_ms": 1e3 * med, "gflops": 2.0 * n ** 3 / med / 1e9}


def analytic_step_flops(config: Config, batch_size: int) -> float:
    """FLOPs of one training step, counted by hand: the MLPs, the read-out and the recurrence.

    Forward: ``2 m k n`` per ``(m, k) @ (k, n)`` matmul, Swish as 4 per element, the complex
    recurrence 8 per state and step (one complex multiply-add). The backward pass is counted as
    twice the forward (two matmuls per matmul; the adjoint recurrence and lambda's gradient).
    The optimizer (about 20 per parameter) and the losses (about 10 per output) are added.
    """
    b, l, n, h, k = batch_size, config.estimation_length, config.n_state, config.hidden_size, config.hidden_layers

    def mlp(rows, n_in):
        dims = [n_in] + [h] * k
        mm = sum(2 * rows * a * c for a, c in zip(dims[:-1], dims[1:])) + 2 * rows * h * 2 * n
        return mm + 4 * rows * h * k

    fwd = (mlp(b * l, config.n_inputs) + mlp(b, config.prediction_length * config.n_targets)
           + 2 * 2 * b * l * n * config.n_targets + 8 * b * l * n + 10 * b * l * (config.n_targets + n))
    n_params = sum(x.size for x in jax.tree_util.tree_leaves(jax.eval_shape(
        lambda: init_params(jax.random.key(0), config))))
    return float(3 * fwd + 20 * n_params)


def xla_flops(compiled) -> float | None:
    """``compiled.cost_analysis()['flops']``, or ``None`` where the backend does not report it."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # some backends raise instead of returning nothing
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    flops = (cost or {}).get("flops")
    return float(flops) if flops is not None and flops > 0 else None


def choose_flops(flops_xla: float | None, flops_analytic: float) -> dict:
    """The FLOP count a case reports: XLA's ``cost_analysis`` where it has one that is at least half
    the analytic count, else the analytic one. XLA's analysis counts the body of a ``while`` loop
    once, not once per trip, so a step whose matmuls run inside a scan (mode ``fused``) would read as
    a few hundred times too few FLOPs. Returns ``flops``, ``flops_source``, ``flops_xla``,
    ``flops_analytic``."""
    use_xla = flops_xla is not None and flops_xla >= 0.5 * flops_analytic
    source = "xla" if use_xla else ("analytic" if flops_xla is None else
                                    "analytic (XLA's cost analysis counts a loop body once)")
    return {"flops": flops_xla if use_xla else flops_analytic, "flops_source": source,
            "flops_xla": flops_xla, "flops_analytic": flops_analytic}


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far, bytes (``ru_maxrss`` is KiB on Linux, B on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(rss if sys.platform == "darwin" else rss * 1024)


def memory_report(compiled, device=None) -> dict:
    """Memory of a compiled step: XLA's static analysis, the device's peak (where reported) and the
    process's peak RSS. ``xla_bytes = argument + output + temp - alias`` (donated buffers counted once)."""
    out: dict = {}
    try:
        ma = compiled.memory_analysis()
    except Exception:
        ma = None
    if ma is not None:
        parts = {k: int(getattr(ma, f"{k}_size_in_bytes", 0) or 0) for k in ("argument", "output", "temp", "alias")}
        out.update({f"xla_{k}_bytes": v for k, v in parts.items()})
        out["xla_bytes"] = parts["argument"] + parts["output"] + parts["temp"] - parts["alias"]
    device = device or jax.devices()[0]
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:
        pass
    if stats and "peak_bytes_in_use" in stats:
        out["device_peak_bytes"] = int(stats["peak_bytes_in_use"])   # process-lifetime peak
    out["process_peak_rss_bytes"] = peak_rss_bytes()                   # process-lifetime peak
    return out
