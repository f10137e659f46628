"""Training-speed benchmark of the recurrence modes (paper section IV-F, Fig. 10).

For each estimation length ``L`` at Table IV's shape (batch 1024, 32 states, 2 x 32 Swish MLPs)
and each concrete recurrence mode, :func:`bench_case` compiles the real training step
(``step.auto_train_step``) and measures

* ``compile_s``: lowering plus XLA compilation, seconds;
* ``step_ms``: the median wall time of at least ``repeats`` steps after two warm-up steps;
* ``forward_ms``: the median of the forward pass alone (``step.objective``: model and loss,
  no gradient), split over the devices as the step is;
* ``devices``: how many devices the step is split over (``step.auto_train_step``, as
  ``train.train`` splits it; on a CPU the CLI gives JAX one device per core);
* ``flops``: the step's floating-point operations from ``compiled.cost_analysis()['flops']``
  (``flops_source: "xla"``), or counted analytically (:func:`analytic_step_flops`,
  ``flops_source: "analytic..."``) where XLA gives none or counts a loop body only once
  (:func:`choose_flops`); both counts are always reported. The analytic count is the model's own
  work: recomputation (the ``fused`` mode rematerialises its scan) is not counted;
* ``memory``: XLA's ``memory_analysis()`` of the compiled step (argument + output + temporary
  bytes, minus donated aliases: ``xla_bytes``), the device's ``peak_bytes_in_use`` where the backend
  reports it (GPU; a process-lifetime peak) and the process's peak resident set size
  (``resource.getrusage``; also a process-lifetime peak, so it only grows across cases).

The device's own float32 matmul rate (:func:`matmul_gflops`, an ``n x n`` matmul, default 2048)
is measured in the same run; each case reports its achieved FLOP/s as a fraction of it.

Ratios are timed alternately (:func:`time_alternately`: one step of each per round), so that a
change in the machine's load falls on both: the step against a straightforward port of the model
(:func:`reference_losses`, :func:`bench_reference`; the speed-up's baseline), K models in one step
against one model (:func:`bench_multi`), and the step at ``2L`` against the step at ``L``
(:func:`bench_doubling`).

The data are random windows of the right shape, not the bench: timings do not depend on values.
Nothing here is a test; the numbers depend on the machine and on what else runs on it.
"""
from __future__ import annotations

import json
import math
import resource
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec

from complexndm_core.common.files import atomic_write_bytes, write_json
from complexndm_core.data.frames import gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.model.losses import inference_loss, smoothness_loss, total_loss
from complexndm_core.model.network import complex_mlp, init_params, readout
from complexndm_core.model.recurrence import MODES, resolve_mode
from complexndm_core.training import sharding
from complexndm_core.training.loop import init_many, smooth_qs
from complexndm_core.training.step import (
    auto_train_step,
    guarded_update,
    make_multi_step,
    make_optimizer,
    objective,
    step_batching,
)

LENGTHS = (128, 256, 512, 768, 1024, 2048)        # estimation lengths of the full benchmark
BENCH_MODES = tuple(m for m in MODES if m != "auto")  # concrete modes: every mode but auto
DEFAULT_REPEATS = 10                              # timed steps per case (after 2 warm-up steps)
BUDGET_REPEATS = 5                                # timed steps per case under --budget-s
WARMUP = 2                                        # untimed steps after compilation
MULTI_KS = (1, 2, 4, 8)                           # model counts of the K-models benchmark
SCHEMA = 1                                        # version of the results JSON

# Paper Fig. 10 / section IV-F, NVIDIA A800 + Xeon Gold 6348, Table IV shape: ms per training batch.
PAPER_A800 = {"device": "NVIDIA A800 (paper, Fig. 10)",
              "step_ms": {128: {"parallel": 13.0, "serial": 14.0}, 768: {"parallel": 33.0, "serial": 72.0}}}


@dataclass(frozen=True)
class Case:
    length: int                  # estimation length L
    mode: str                    # concrete recurrence mode
    batch_size: int              # windows per step
    repeats: int                 # timed steps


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


# --------------------------------------------------------------------------- small measurements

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


def time_calls(call, n: int) -> list[float]:
    """Wall times (s) of ``n`` calls of ``call()``, each waited for with ``jax.block_until_ready``."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return times


def time_alternately(calls: dict, repeats: int) -> dict[str, list[float]]:
    """Wall times (ms) of ``repeats`` rounds of every call in ``calls`` (``{name: call}``), one of
    each per round after ``WARMUP`` untimed calls each, so that a change in the machine's load falls
    on all of them alike: ``{name: [ms, ...]}``."""
    for call in calls.values():
        time_calls(call, WARMUP)
    out: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            out[name].append(1e3 * time_calls(call, 1)[0])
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


# --------------------------------------------------------------------------- one case

def compiled_step(config: Config, mode: str, key: jax.Array, reference: bool = False) -> dict:
    """The one-model training step (``step.auto_train_step``: split over the devices where
    ``train.train`` would split it), compiled on random windows, ready to call: ``{"call"`` (one
    step, updating ``state``), ``"compiled", "compile_s", "mesh", "state" {"p", "s"}, "data" (u_all,
    y_all, starts)}``. ``reference``: the straightforward port's step instead (:func:`reference_step`,
    one device)."""
    k_init, k_data = jax.random.split(key)
    params = init_params(k_init, config)
    optimizer = make_optimizer(config, total_steps=1000)
    with jax.numpy_dtype_promotion("standard"):
        opt_state = optimizer.init(params)
    data = random_series(k_data, config, config.batch_size)
    if reference:
        step, mesh = reference_step(config, optimizer), None
    else:
        step, mesh = auto_train_step(config, optimizer, mode, config.batch_size)
    if mesh is not None:
        params, opt_state = sharding.replicate(params, mesh), sharding.replicate(opt_state, mesh)
        u_all, y_all, starts = data
        data = sharding.replicate(u_all, mesh), sharding.replicate(y_all, mesh), sharding.shard_batch(starts, mesh)
    t0 = time.perf_counter()
    compiled = step.lower(params, opt_state, *data).compile()
    compile_s = time.perf_counter() - t0
    state = {"p": params, "s": opt_state}

    def call():
        state["p"], state["s"], m = compiled(state["p"], state["s"], *data)
        return m

    return {"call": call, "compiled": compiled, "compile_s": compile_s, "mesh": mesh, "state": state, "data": data}


def bench_case(case: Case, *, key: jax.Array, matmul: dict | None = None, forward: bool = True,
               base: Config | None = None) -> dict:
    """Compile and time the real training step (and the forward pass) of one ``case``.

    Returns a JSON-ready record: ``length, mode, batch_size, repeats, compile_s, step_ms`` (median),
    ``step_ms_all`` (every timed step), ``forward_ms``, ``forward_compile_s``, ``flops``,
    ``flops_source``, ``flops_analytic``, ``gflops_achieved``, ``matmul_fraction`` (when ``matmul``
    is given) and ``memory`` (see :func:`memory_report`).
    """
    config = bench_config(case.length, case.batch_size, base)
    ready = compiled_step(config, case.mode, key)
    compiled, mesh, state = ready["compiled"], ready["mesh"], ready["state"]
    u_all, y_all, starts = ready["data"]
    time_calls(ready["call"], WARMUP)
    times = time_calls(ready["call"], case.repeats)
    step_s = statistics.median(times)
    rec = {"length": case.length, "mode": case.mode, "batch_size": case.batch_size, "repeats": case.repeats,
           "devices": sharding.mesh_devices(mesh), "compile_s": ready["compile_s"],
           "step_ms": 1e3 * step_s, "step_ms_all": [1e3 * t for t in times],
           "memory": memory_report(compiled)}

    flops_x = xla_flops(compiled)
    flops_a = analytic_step_flops(config, case.batch_size)
    rec.update(choose_flops(flops_x, flops_a))
    rec["gflops_achieved"] = rec["flops"] / step_s / 1e9
    if matmul:
        rec["matmul_fraction"] = rec["gflops_achieved"] / matmul["gflops"]

    if forward:
        P, L, mode = config.prediction_length, config.estimation_length, case.mode

        def fwd(p, u_a, y_a, s):
            y_past, u, y = gather_windows(u_a, y_a, s, P, L)
            return objective(p, y_past, u, y, config.smooth_q, mode)

        if mesh is not None:     # split as the step is: each device its part of the batch, losses averaged
            rep, data = PartitionSpec(), PartitionSpec(sharding.AXIS)
            local = fwd
            fwd = jax.shard_map(lambda *a: jax.lax.pmean(local(*a), sharding.AXIS), mesh=mesh,
                                in_specs=(rep, rep, rep, data), out_specs=rep, check_vma=False)
        t0 = time.perf_counter()
        fwd_c = jax.jit(fwd).lower(state["p"], u_all, y_all, starts).compile()
        rec["forward_compile_s"] = time.perf_counter() - t0
        time_calls(lambda: fwd_c(state["p"], u_all, y_all, starts), 1)
        rec["forward_ms"] = 1e3 * statistics.median(
            time_calls(lambda: fwd_c(state["p"], u_all, y_all, starts), case.repeats))
    return rec


# --------------------------------------------------------------------------- the reference port

def reference_losses(params: dict, y_past: jax.Array, u: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(l_inf, l_smth)`` as a straightforward port of the paper's model computes them: the
    baseline of the step-time target, on the same parameters.

    Complex arrays throughout, the model's literal MLPs and read-out (``model.complex_mlp``,
    ``model.readout``) on 3-D ``(B, L, F)`` arrays, lambda tiled to ``(B, L, N)`` and
    ``jax.lax.associative_scan`` over time, all states stored, autodiff for the gradient. Args as
    :func:`complexndm_core.model.network.fused_losses`; equal to it to float rounding.
    """
    B, L = u.shape[0], u.shape[1]
    x0 = complex_mlp(params["f0"], y_past)                                     # (B, N)
    bu = complex_mlp(params["fu"], u)                                          # (B, L, N)
    lam = eigenvalues(params["v_log"], params["theta_log"])
    lam_t = jnp.tile(lam, (B, L, 1))                                           # (B, L, N)
    bu = bu.at[:, 0].add(lam[None, :] * x0)
    _, xs = jax.lax.associative_scan(lambda a, b: (a[0] * b[0], b[0] * a[1] + b[1]), (lam_t, bu), axis=1)
    return inference_loss(readout(params, xs), y), smoothness_loss(jnp.concatenate([x0[:, None], xs], axis=1))


def reference_step(config: Config, optimizer):
    """Jitted ``step(params, opt_state, u_all, y_all, starts) -> (params, opt_state, metrics)`` of the
    straightforward port: eq. 9 (``losses.total_loss``) on :func:`reference_losses`, its gradient by
    autodiff, and the trainer's own update (``step.guarded_update``), on one device."""
    P, L, q = config.prediction_length, config.estimation_length, config.smooth_q

    def step(params, opt_state, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        loss, grads = jax.value_and_grad(lambda p: total_loss(*reference_losses(p, y_past, u, y), q))(params)
        params, opt_state, grad_norm, finite, _ = guarded_update(optimizer, params, opt_state, grads, loss)
        return params, opt_state, {"loss": loss, "grad_norm": grad_norm, "finite": finite}

    return jax.jit(step, donate_argnums=(0, 1))


def bench_reference(length: int = 128, *, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS, key: jax.Array,
                    mode: str | None = None, base: Config | None = None) -> dict:
    """The training step ``train.train`` runs (in ``mode``, default what ``auto`` picks) against the
    same step with :func:`reference_losses`, timed alternately (:func:`time_alternately`).

    Returns ``{"length", "batch_size", "mode", "devices", "reference_ms", "best_ms"`` (medians),
    ``"speedup"`` (the ratio of the medians), ``"speedup_paired"`` (the median of the per-round
    ratios), ``"reference_compile_s", "reference_ms_all", "best_ms_all"}``.
    """
    mode = mode or resolve_mode("auto", length)
    config = bench_config(length, batch_size, base)
    best = compiled_step(config, mode, key)
    ref = compiled_step(config, mode, key, reference=True)
    ms = time_alternately({"reference": ref["call"], "best": best["call"]}, repeats)
    r = ratio_stats(ms["reference"], ms["best"])
    return {"length": length, "batch_size": batch_size, "mode": mode, "devices": sharding.mesh_devices(best["mesh"]),
            "reference_ms": statistics.median(ms["reference"]), "best_ms": statistics.median(ms["best"]),
            "speedup": r["ratio"], "speedup_paired": r["ratio_paired"], "reference_compile_s": ref["compile_s"],
            "reference_ms_all": ms["reference"], "best_ms_all": ms["best"]}


def doubling_lengths(lengths) -> list[int]:
    """The lengths of ``lengths`` that belong to a doubling pair ``(L, 2L)``, ascending."""
    have = set(int(n) for n in lengths)
    return sorted(n for n in have if 2 * n in have or (n % 2 == 0 and n // 2 in have))


def bench_doubling(lengths, *, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS, key: jax.Array,
                   base: Config | None = None) -> dict:
    """Step time against estimation length with all of ``lengths`` timed alternately (one step of each
    length per round, :func:`time_alternately`), each in the mode ``auto`` picks there, so that the
    doubling ratios ``step(2L) / step(L)`` are measured under one load: a drift in the machine's speed
    during a sweep over lengths falls on both sides of each ratio alike.

    Returns ``{"batch_size", "lengths", "modes" {L: mode}, "step_ms" {L: median}, "step_ms_all"
    {L: [ms, ...]}, "pairs": [{"length", "doubled", "ratio", "ratio_paired"}]}`` (keys ``str(L)``),
    one pair for every ``L`` whose double is in ``lengths``; ``ratio`` is the ratio of the medians.
    """
    lengths = doubling_lengths(lengths)
    modes = {n: resolve_mode("auto", n) for n in lengths}
    steps = {n: compiled_step(bench_config(n, batch_size, base), modes[n], jax.random.fold_in(key, n)) for n in lengths}
    ms = time_alternately({n: s["call"] for n, s in steps.items()}, repeats)
    del steps
    pairs = [{"length": n, "doubled": 2 * n, **ratio_stats(ms[2 * n], ms[n])} for n in lengths if 2 * n in ms]
    return {"batch_size": batch_size, "lengths": lengths, "modes": {str(n): m for n, m in modes.items()},
            "step_ms": {str(n): statistics.median(ms[n]) for n in lengths},
            "step_ms_all": {str(n): ms[n] for n in lengths}, "pairs": pairs}


# --------------------------------------------------------------------------- a whole run

def _estimate_case_s(done: list[dict], case: Case, repeats: int) -> float:
    """Seconds a case will take, its compiles included: scaled linearly in ``L`` from the longest
    finished case of the same mode (compile taken as it was); before a mode has run, from the longest
    finished case of any mode with the slowest compile measured so far; 0 when nothing has run (the
    first case always runs)."""
    timed = [r for r in done if "step_ms" in r]
    same = [r for r in timed if r["mode"] == case.mode]
    if not timed:
        return 0.0
    ref = max(same or timed, key=lambda r: r["length"])
    scale = case.length / ref["length"] * case.batch_size / ref["batch_size"]
    per_step = ref["step_ms"] / 1e3 * scale
    fwd = ref.get("forward_ms", 0.0) / 1e3 * scale
    compile_s = (ref["compile_s"] + ref.get("forward_compile_s", 0.0)) if same else \
        max(r["compile_s"] + r.get("forward_compile_s", 0.0) for r in timed)
    return compile_s + (WARMUP + repeats) * per_step + (repeats + 1) * fwd


def case_order(lengths, modes, batch_size: int, repeats: int) -> list[Case]:
    """The cases in the order they run: every ``(length, mode)`` in ascending length, at each length
    the mode ``auto`` picks there first (so a budget that allows little still times the mode training
    uses: the first case always runs)."""
    lengths = sorted(set(int(x) for x in lengths))
    return [Case(length, m, batch_size, repeats) for length in lengths
            for m in sorted(modes, key=lambda m: m != resolve_mode("auto", length))]


def run_bench(lengths=LENGTHS, modes=BENCH_MODES, *, batch_size: int = 1024, repeats: int | None = None,
              budget_s: float | None = None, seed: int = 0, forward: bool = True, multi_ks=(),
              multi_batch_size: int | None = None, reference: bool = True, doubling: bool = True,
              progress=None, base: Config | None = None, started: float | None = None) -> dict:
    """Benchmark every ``(length, mode)`` in :func:`case_order`; returns the results JSON object.

    With ``budget_s``, repeats default to :data:`BUDGET_REPEATS` and a case whose estimated time,
    compiles included (:func:`_estimate_case_s`, from the cases already run), would overrun the budget
    is skipped and listed under ``skipped`` with its estimate; only the first case runs whatever it
    costs. The budget counts from ``started`` (a ``time.perf_counter()`` value, e.g. the process
    start; default now).
    ``progress(message)`` is called before each case.
    ``base`` replaces Table IV's ``Config()`` as the model (e.g. a tiny one for tests). With
    ``reference``, the shortest length's ``auto`` step is also timed against the straightforward
    port (:func:`bench_reference`, under ``"reference"``). With ``doubling``, the measured lengths that
    form doubling pairs are timed once more, alternately (:func:`bench_doubling`, under ``"doubling"``).
    """
    say = progress or (lambda msg: None)
    for m in modes:
        if m not in BENCH_MODES:
            raise ValueError(f"mode must be one of {', '.join(BENCH_MODES)} (got {m!r})")
    for length in lengths:
        if not (isinstance(length, int) and length > 0):
            raise ValueError(f"lengths must be positive integers (got {length!r})")
    if not (isinstance(batch_size, int) and batch_size > 0):
        raise ValueError(f"batch size must be a positive integer (got {batch_size!r})")
    reps = repeats if repeats is not None else (BUDGET_REPEATS if budget_s is not None else DEFAULT_REPEATS)
    if reps < 1:
        raise ValueError(f"repeats must be >= 1 (got {reps})")
    budget = Budget(budget_s) if started is None else Budget(budget_s, started)
    key = jax.random.key(seed)
    dev = sharding.device_info()
    say(f"device: {dev['name']} ({dev['platform']}, {dev['count']} device(s))")
    say("matmul rate: 2048 x 2048 float32")
    matmul = matmul_gflops(2048, repeats=max(3, min(reps, 10)))
    results, skipped = [], []
    cases = case_order(lengths, modes, batch_size, reps)
    for i, case in enumerate(cases):
        est = _estimate_case_s(results, case, reps)
        if results and not budget.allows(est):
            skipped.append({"length": case.length, "mode": case.mode, "estimate_s": est,
                            "reason": f"estimated {est:.0f} s, compiles included, would overrun the "
                                      f"{budget_s:g} s budget"})
            say(f"[{i + 1}/{len(cases)}] L={case.length} {case.mode}: skipped (budget)")
            continue
        say(f"[{i + 1}/{len(cases)}] L={case.length} {case.mode}: compiling and timing")
        rec = bench_case(case, key=jax.random.fold_in(key, i), matmul=matmul, forward=forward, base=base)
        rec["auto_picks"] = resolve_mode("auto", case.length)
        results.append(rec)
        say(f"[{i + 1}/{len(cases)}] L={case.length} {case.mode}: step {rec['step_ms']:.1f} ms, "
            f"compile {rec['compile_s']:.1f} s")
    model = bench_config(min(lengths), batch_size, base).to_dict()
    out = {"schema": SCHEMA, "kind": "bench", "device": dev, "model": {k: model[k] for k in (
               "n_state", "hidden_size", "hidden_layers", "prediction_length", "n_inputs", "n_targets", "smooth_q")}, "jax_version": jax.__version__,
           "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "batch_size": batch_size, "repeats": reps,
           "budget_s": budget_s, "lengths": sorted(set(int(x) for x in lengths)), "modes": list(modes),
           "matmul": matmul, "results": results, "skipped": skipped,
           "auto": {str(length): resolve_mode("auto", length) for length in sorted(set(lengths))},
           "memory_note": ("xla_bytes: compiled.memory_analysis() argument + output + temp - alias; "
                           "device_peak_bytes: device.memory_stats()['peak_bytes_in_use'] (GPU, process "
                           "lifetime); process_peak_rss_bytes: resource.getrusage ru_maxrss (process lifetime)"),
           "paper": {"device": PAPER_A800["device"],
                     "step_ms": {str(k): v for k, v in PAPER_A800["step_ms"].items()}}}

    def extra(name: str, what, est: float, message: str, run) -> None:
        """Run one of the alternated comparisons into ``out[name]`` if its estimate fits the budget."""
        if budget.allows(est) or not results:
            say(message)
            out[name] = run()
        else:
            skipped.append({name: what, "estimate_s": est,
                            "reason": f"estimated {est:.0f} s, compiles included, would overrun the budget"})

    short = min(lengths)
    if reference and results:
        extra("reference", short, _estimate_reference_s(results, short, reps),
              f"reference port: L = {short}, against the {resolve_mode('auto', short)} step",
              lambda: bench_reference(short, batch_size=batch_size, repeats=reps,
                                      key=jax.random.fold_in(key, 20_000), base=base))
    pair_lengths = doubling_lengths(r["length"] for r in results)
    if doubling and pair_lengths:
        extra("doubling", pair_lengths, _estimate_doubling_s(results, pair_lengths, reps),
              f"doubling: L = {', '.join(map(str, pair_lengths))} timed alternately",
              lambda: bench_doubling(pair_lengths, batch_size=batch_size, repeats=reps,
                                     key=jax.random.fold_in(key, 30_000), base=base))
    if multi_ks:
        mb = multi_batch_size or batch_size
        extra("multi", list(multi_ks), _estimate_multi_s(results, multi_ks, mb, reps),
              f"K models: K = {', '.join(map(str, multi_ks))} at batch {mb}, L = {short}",
              lambda: bench_multi(multi_ks, length=short, batch_size=mb, repeats=reps,
                                  key=jax.random.fold_in(key, 10_000), base=base))
    out["wall_s"] = budget.elapsed()
    out["targets"] = targets_report(out)
    return out


def _estimate_reference_s(results: list[dict], length: int, repeats: int) -> float:
    """Seconds :func:`bench_reference` will take: the port taken as 8 times the best step at ``length``
    (an upper bound of its ratio, which the benchmark prints), two compiles as the slowest there."""
    here = [r for r in results if r["length"] == length] or results
    best = min(r["step_ms"] for r in here) / 1e3
    return 2 * max(r["compile_s"] for r in here) + (WARMUP + repeats) * 9 * best


def _estimate_doubling_s(results: list[dict], lengths, repeats: int) -> float:
    """Seconds :func:`bench_doubling` will take: every length's best step and slowest compile as measured."""
    by = {}
    for r in results:
        if r["length"] in lengths:
            best, comp = by.get(r["length"], (math.inf, 0.0))
            by[r["length"]] = (min(best, r["step_ms"] / 1e3), max(comp, r["compile_s"]))
    return sum(comp + (WARMUP + repeats) * step for step, comp in by.values())


def _estimate_multi_s(results: list[dict], ks, batch_size: int, repeats: int) -> float:
    serial = [r for r in results if r["mode"] == "serial"] or results
    if not serial:
        return 0.0
    ref = min(serial, key=lambda r: r["length"])
    per = ref["step_ms"] / 1e3 * batch_size / ref["batch_size"]
    return sum((WARMUP + repeats) * per * (k + k) + 2 * ref["compile_s"] for k in ks)


def bench_multi(ks=MULTI_KS, *, length: int = 128, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS,
                key: jax.Array, mode: str | None = None, base: Config | None = None) -> dict:
    """Cost of ``K`` models trained in one step (:func:`compiled_multi_step`, as ``train_many`` runs
    it) against one model's step (the step ``train.train`` runs), for each ``K`` in ``ks``, in ``mode``
    (default: what ``auto`` picks at ``length``). For each ``K`` the two are timed alternately
    (:func:`time_alternately`), so each row's ratio is measured under one load.

    Returns ``{"length", "batch_size", "mode", "single_ms"`` (median of every single step timed),
    ``"rows": [{"k", "k_models_ms", "single_ms", "k_singles_ms", "ratio_to_one", "ratio_paired",
    "speedup_vs_singles", "compile_s", "batching", "devices", "split"}]}``; ``ratio_to_one`` is the
    K-model step's median over the single step's in the same rounds (the target: at most 4 at K = 8).
    """
    mode = mode or resolve_mode("auto", length)
    config = bench_config(length, batch_size, base).replace(mode=mode)
    single = compiled_step(config, mode, key)
    rows, all_single = [], []
    for k in ks:
        ready = compiled_multi_step(config, int(k), key=jax.random.fold_in(key, int(k)))
        ms = time_alternately({"one": single["call"], "k": ready["call"]}, repeats)
        one_ms, k_ms = statistics.median(ms["one"]), statistics.median(ms["k"])
        r = ratio_stats(ms["k"], ms["one"])
        all_single += ms["one"]
        rows.append({"k": int(k), "k_models_ms": k_ms, "single_ms": one_ms, "k_singles_ms": k * one_ms,
                     "ratio_to_one": r["ratio"], "ratio_paired": r["ratio_paired"],
                     "speedup_vs_singles": k * one_ms / k_ms, "compile_s": ready["compile_s"],
                     **{n: ready[n] for n in ("batching", "devices", "split")},
                     "memory": memory_report(ready["compiled"])})
        del ready
    return {"length": length, "batch_size": batch_size, "mode": mode, "single_ms": statistics.median(all_single),
            "rows": rows}


def compiled_multi_step(config: Config, k: int, *, key: jax.Array, order: str = "per_model",
                        batching: str = "auto") -> dict:
    """The step of ``k`` copies of ``config`` (different seeds) on random windows, placed and compiled
    as ``train.train_many`` runs it (split over the local devices as ``sharding.multi_mesh`` says),
    ready to call: ``{"call"`` (one step), ``"compiled", "compile_s", "k", "batching", "devices", "split"}``."""
    configs = [config.replace(seed=config.seed + i) for i in range(k)]
    params = init_many([jax.random.fold_in(key, i) for i in range(k)], configs)
    optimizer = make_optimizer(config, total_steps=1000)
    opt_state = jax.vmap(optimizer.init)(params)
    u_all, y_all, starts = random_series(jax.random.fold_in(key, 99_999), config, k * config.batch_size)
    starts = starts.reshape(k, config.batch_size) if order == "per_model" else starts[:config.batch_size]
    mesh, split = sharding.multi_mesh(k, config.batch_size)
    put = lambda tree: sharding.place(tree, mesh, split)
    params, opt_state = put(params), put(opt_state)
    q, active = put(smooth_qs(configs)), put(jnp.ones((k,), bool))
    starts = sharding.place_starts(starts, mesh, split)
    t0 = time.perf_counter()
    compiled = make_multi_step(config, optimizer, config.mode, order, batching, mesh, split).lower(
        params, opt_state, u_all, y_all, starts, q, active).compile()
    compile_s = time.perf_counter() - t0
    st = {"p": params, "s": opt_state}

    def call():
        st["p"], st["s"], m, ok = compiled(st["p"], st["s"], u_all, y_all, starts, q, active)
        return m

    return {"call": call, "compiled": compiled, "compile_s": compile_s, "k": k,
            "batching": step_batching(batching, config.batch_size, mesh, split),
            "devices": sharding.mesh_devices(mesh), "split": split}


def time_multi_step(config: Config, k: int, *, repeats: int = 10, key: jax.Array, order: str = "per_model",
                    batching: str = "auto") -> dict:
    """Time :func:`compiled_multi_step`: ``{"k", "batching", "devices", "split", "compile_s", "step_ms"
    (median of ``repeats``), "step_ms_all", "memory"}``."""
    ready = compiled_multi_step(config, k, key=key, order=order, batching=batching)
    time_calls(ready["call"], WARMUP)
    times = time_calls(ready["call"], repeats)
    return {**{n: ready[n] for n in ("k", "batching", "devices", "split", "compile_s")},
            "step_ms": 1e3 * statistics.median(times), "step_ms_all": [1e3 * t for t in times],
            "memory": memory_report(ready["compiled"])}


# --------------------------------------------------------------------------- reading the results

def best_mode_table(results: dict | list) -> dict:
    """``{platform: {str(length): fastest mode}}`` from one or more results objects (or their
    ``results`` lists): the mode with the smallest median step time at each length; later results
    objects override earlier ones for the same platform and length. This is what
    ``complexndm bench --write-table`` saves to ``complexndm_core/model/mode_table.json``."""
    objs = results if isinstance(results, list) else [results]
    table: dict[str, dict[str, str]] = {}
    for obj in objs:
        platform = obj.get("device", {}).get("platform", "unknown")
        best: dict[int, tuple[float, str]] = {}
        for r in obj.get("results", []):
            if "step_ms" not in r:
                continue
            cur = best.get(r["length"])
            if cur is None or r["step_ms"] < cur[0]:
                best[r["length"]] = (r["step_ms"], r["mode"])
        if best:
            table.setdefault(platform, {}).update({str(k): best[k][1] for k in sorted(best)})
    return table


def step_table(results: dict) -> dict[int, dict[str, float]]:
    """``{length: {mode: step_ms}}`` of a results object."""
    out: dict[int, dict[str, float]] = {}
    for r in results.get("results", []):
        out.setdefault(int(r["length"]), {})[r["mode"]] = float(r["step_ms"])
    return dict(sorted(out.items()))


def targets_report(results: dict) -> dict:
    """The benchmark's targets, measured (``None`` where the run lacks the case):

    * ``step_ms_L128``: the best mode's step at L = 128 (goal <= 100 ms on the CPU);
    * ``compile_s_max``: the slowest compile (goal < 20 s);
    * ``peak_bytes_L128``: the largest memory figure at L = 128 (goal < 2 GB);
    * ``best_over_parallel_L2048``: associative_scan (parallel) step over the best mode's at L = 2048 (goal >= 2);
    * ``worst_doubling_ratio``: the largest ``step(2L) / step(L)`` (goal <= 2): from the lengths timed
      alternately (:func:`bench_doubling`) where the run has them, else from the best mode's medians;
    * ``speedup_vs_reference_L128``: the straightforward port's step over ``auto``'s at L = 128,
      timed alternately (goal >= 10; :func:`bench_reference`).
    """
    table = step_table(results)
    best = {length: min(row.values()) for length, row in table.items() if row}
    rows = results.get("results", [])
    rep: dict = {"step_ms_L128": best.get(128),
                 "compile_s_max": max((r["compile_s"] for r in rows if "compile_s" in r), default=None)}
    mem128 = [max(v for k, v in r["memory"].items() if k in ("xla_bytes", "device_peak_bytes"))
              for r in rows if r["length"] == 128 and r.get("memory", {}).get("xla_bytes")]
    rep["peak_bytes_L128"] = max(mem128) if mem128 else None
    row = table.get(2048, {})
    rep["best_over_parallel_L2048"] = row["parallel"] / min(row.values()) if "parallel" in row else None
    pairs = (results.get("doubling") or {}).get("pairs")
    ratios = ([p["ratio"] for p in pairs] if pairs else
              [best[2 * length] / best[length] for length in best if 2 * length in best])
    rep["worst_doubling_ratio"] = max(ratios) if ratios else None
    ref = results.get("reference") or {}
    rep["speedup_vs_reference_L128"] = ref.get("speedup") if ref.get("length") == 128 else None
    return rep


def multi_row_label(row: dict) -> str:
    """How a K-models row ran, e.g. ``"map, 2 device(s) split by batch"``."""
    return (f"{row.get('batching', 'vmap')}, {row.get('devices', 1)} device(s)"
            + (f" split by {row['split']}" if row.get("split") else ""))


def doubling_summary(doubling: dict, arrow: str = "->", times: str = " x") -> str:
    """One line of :func:`bench_doubling`'s ratios, e.g. ``"... 128 -> 256: 1.35 x, 256 -> 512: 1.98 x"``."""
    return "Doubling the length (all lengths timed alternately): " + ", ".join(
        f"{p['length']} {arrow} {p['doubled']}: {p['ratio']:.2f}{times}" for p in doubling["pairs"])


def coverage(results: dict) -> str:
    """What a benchmark measured and what it left out, in words: the cases timed, the wall time
    against the budget, and each case or comparison the budget skipped with its estimate."""
    done = [f"L = {r['length']} {r['mode']}" for r in results.get("results", [])]
    budget, wall = results.get("budget_s"), results.get("wall_s")
    text = f"Measured {len(done)} case{'s' if len(done) != 1 else ''} ({', '.join(done) or 'none'})"
    if wall is not None:
        text += f" in {wall:.0f} s" + (f" against a {budget:g} s budget, compiles included; the first case "
                                       "runs whatever it costs" if budget is not None else "")
    left = []
    for sk in results.get("skipped", []):
        what = (f"L = {sk['length']} {sk['mode']}" if "length" in sk and "mode" in sk
                else next(f"the {k} comparison" for k in sk if k not in ("reason", "estimate_s")))
        left.append(what + (f" (estimated {sk['estimate_s']:.0f} s)" if "estimate_s" in sk else ""))
    return text + (". Left out: " + ", ".join(left) + "." if left else ". Nothing was left out.")


def format_table(results: dict) -> str:
    """Plain-text table: one row per length, step ms per mode, forward ms, compile s, memory MB, FLOP fraction."""
    modes = results.get("modes") or BENCH_MODES
    rows = [["L"] + [f"{m} ms" for m in modes] + [f"{m} fwd ms" for m in modes] + [f"{m} compile s" for m in modes]
            + ["xla MB (max)", "matmul frac (best)", "auto"]]
    by = {(r["length"], r["mode"]): r for r in results.get("results", [])}
    for length in sorted({r["length"] for r in results.get("results", [])}):
        recs = [by.get((length, m)) for m in modes]
        got = [r for r in recs if r]
        best = min(got, key=lambda r: r["step_ms"])
        mem = max(r["memory"].get("xla_bytes", 0) for r in got) / 2 ** 20
        rows.append([str(length)] + [f"{r['step_ms']:.1f}" if r else "-" for r in recs]
                    + [f"{r['forward_ms']:.1f}" if r and "forward_ms" in r else "-" for r in recs]
                    + [f"{r['compile_s']:.1f}" if r else "-" for r in recs]
                    + [f"{mem:.0f}", f"{best.get('matmul_fraction', math.nan):.3f}", best.get("auto_picks", "-")])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    mm = results.get("matmul")
    if mm:
        lines.append(f"matmul {mm['n']}x{mm['n']} float32: {mm['gflops']:.1f} GFLOP/s")
    lines.append(coverage(results))
    ref = results.get("reference")
    if ref:
        lines.append(f"reference port (L={ref['length']}, batch {ref['batch_size']}, timed alternately): "
                     f"{ref['reference_ms']:.1f} ms against {ref['mode']} {ref['best_ms']:.1f} ms = "
                     f"{ref['speedup']:.2f} x faster (median of per-round ratios {ref['speedup_paired']:.2f} x)")
    if results.get("doubling"):
        lines.append(doubling_summary(results["doubling"]))
    multi = results.get("multi")
    if multi:
        lines.append(f"K models (L={multi['length']}, batch {multi['batch_size']}, {multi['mode']}), each K timed "
                     f"alternately with one model (median {multi['single_ms']:.1f} ms):")
        for r in multi["rows"]:
            how = multi_row_label(r)
            lines.append(f"  K={r['k']} ({how}): {r['k_models_ms']:.1f} ms = {r['ratio_to_one']:.2f} x one model "
                         f"({r.get('single_ms', multi['single_ms']):.1f} ms); "
                         f"{r['speedup_vs_singles']:.2f} x faster than {r['k']} single steps")
    return "\n".join(lines)


def write_results(results: dict, out_dir, figure=None) -> dict:
    """Write ``bench.json`` under ``out_dir``, and ``figure`` (a Plotly figure of the results, e.g.
    ``bench_figure.speed_figure``) as ``bench_figure.json`` and ``bench_figure.html`` when given;
    returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "bench.json"}
    write_json(paths["json"], results)
    if figure is not None:
        paths.update(figure_json=out / "bench_figure.json", html=out / "bench_figure.html")
        atomic_write_bytes(paths["figure_json"], figure.to_json().encode())
        atomic_write_bytes(paths["html"], figure.to_html(include_plotlyjs=True, full_html=True).encode())
    return {k: str(v) for k, v in paths.items()}


def write_mode_table(table: dict, path) -> None:
    """Merge ``table`` into the JSON mode table at ``path`` (other platforms are kept)."""
    path = Path(path)
    old = json.loads(path.read_text()) if path.exists() else {}
    for platform, rows in table.items():
        old.setdefault(platform, {}).update(rows)
    write_json(path, old)
