"""Training-speed benchmark of the recurrence modes (paper section IV-F, Fig. 10).

For each estimation length ``L`` at Table IV's shape (batch 1024 unless given, 32 states, 2 x 32
Swish MLPs) and each concrete recurrence mode, :func:`bench_case` builds and compiles the trainer's
own call of steps (``speed.trainer``: ``training.program``'s plan and ``step.make_steps``, run as
``loop.train`` runs it, ``program.steps_per_call`` steps a call) and measures

* ``compile_s`` and ``lower_s``: lowering plus XLA compilation, and the lowering alone (what a
  compile-cache hit still pays), seconds;
* ``step_ms``: the median over ``repeats`` calls of a call's wall time over its steps, after two
  warm-up calls; ``steps_per_call``: the steps of each call;
* ``forward_ms``: the median of the forward pass alone (``step.objective``: model and loss,
  no gradient), split over the devices as the step is;
* ``devices``: how many devices the step is split over (as ``loop.train`` splits it; on a CPU the
  CLI gives JAX one device per core);
* ``flops``: the step's floating-point operations, counted analytically
  (:func:`~complexndm_core.speed.measure.analytic_step_flops`) where XLA counts a loop body only
  once (:func:`~complexndm_core.speed.measure.choose_flops`); both counts are always reported;
* ``memory``: XLA's ``memory_analysis()`` of the compiled call, the device's peak where the backend
  reports it (GPU) and the process's peak resident set size (``measure.memory_report``).

The device's own float32 matmul rate (``measure.matmul_gflops``) is measured in the same run; each
case reports its achieved FLOP/s as a fraction of it. Ratios are timed alternately
(``measure.time_alternately``), so that a change in the machine's load falls on both sides: the
step against a straightforward port of the model (``reference.bench_reference``), K models in one
step against one model (:func:`bench_multi`), and the step at ``2L`` against the step at ``L``
(:func:`bench_doubling`). ``complexndm bench --write-table`` saves each length's and batch's
fastest mode and step times (``report.best_mode_table``), which ``auto`` and the time estimates
read. The data are random windows of the right shape: timings do not depend on values.
"""
from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass

import jax
from jax.sharding import PartitionSpec

from complexndm_core.data.frames import gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.recurrence import resolve_mode
from complexndm_core.speed.measure import (  # noqa: F401  (the benchmark's API)
    WARMUP,
    Budget,
    analytic_step_flops,
    bench_config,
    choose_flops,
    matmul_gflops,
    memory_report,
    random_series,
    ratio_stats,
    time_alternately,
    time_calls,
    xla_flops,
)
from complexndm_core.speed.reference import bench_reference, reference_losses, reference_step  # noqa: F401
from complexndm_core.speed.report import (  # noqa: F401
    BENCH_MODES,
    best_mode_table,
    coverage,
    doubling_summary,
    format_table,
    multi_row_label,
    run_defaults,
    step_table,
    targets_report,
    write_mode_table,
    write_results,
)
from complexndm_core.speed.trainer import TrainerCall, time_trainer, trainer_call
from complexndm_core.training import sharding
from complexndm_core.training.step import objective

LENGTHS = (128, 256, 512, 768, 1024, 2048)        # estimation lengths of the full benchmark (Fig. 10)
TABLE_LENGTHS = (8, 32, 64, 128, 256, 512, 1024, 2048)   # lengths of --write-table: the short epochs' on
TABLE_BATCHES = (2, 16, 64, 1024)                 # batches of --write-table: the recipe's, the sweeps', Table IV's
DEFAULT_REPEATS = 10                              # timed calls per case (after 2 warm-up calls)
BUDGET_REPEATS = 5                                # timed calls per case under --budget-s
MULTI_KS = (1, 2, 4, 8)                           # model counts of the K-models benchmark
SCHEMA = 2                                        # version of the results JSON

# Paper Fig. 10 / section IV-F, NVIDIA A800 + Xeon Gold 6348, Table IV shape: ms per training batch.
PAPER_A800 = {"device": "NVIDIA A800 (paper, Fig. 10)",
              "step_ms": {128: {"parallel": 13.0, "serial": 14.0}, 768: {"parallel": 33.0, "serial": 72.0}}}


@dataclass(frozen=True)
class Case:
    length: int                  # estimation length L
    mode: str                    # concrete recurrence mode
    batch_size: int              # windows per step
    repeats: int                 # timed calls


# --------------------------------------------------------------------------- one case

def _forward_ms(config: Config, ready: TrainerCall, repeats: int) -> dict:
    """The forward pass alone (``step.objective``) at the trainer's parameters and a batch of its
    windows, split over the devices as the step is: ``{"forward_ms", "forward_compile_s"}``."""
    P, L, mode, mesh = config.prediction_length, config.estimation_length, ready.plan.mode, ready.plan.mesh
    params = jax.tree_util.tree_map(lambda x: x[0], ready.placed.params)
    st = ready.placed
    starts = ready.starts[0, 0] if ready.starts.ndim == 3 else ready.starts[0]

    def fwd(p, u_a, y_a, s):
        y_past, u, y = gather_windows(u_a, y_a, s, P, L)
        return objective(p, y_past, u, y, config.smooth_q, mode)

    if mesh is not None:     # split as the step is: each device its part of the batch, losses averaged
        rep, data = PartitionSpec(), PartitionSpec(sharding.AXIS)
        local = fwd
        fwd = jax.shard_map(lambda *a: jax.lax.pmean(local(*a), sharding.AXIS), mesh=mesh,
                            in_specs=(rep, rep, rep, data), out_specs=rep, check_vma=False)
        params, starts = sharding.replicate(params, mesh), sharding.shard_batch(starts, mesh)
    t0 = time.perf_counter()
    fwd_c = jax.jit(fwd).lower(params, st.u_all, st.y_all, starts).compile()
    compile_s = time.perf_counter() - t0
    time_calls(lambda: fwd_c(params, st.u_all, st.y_all, starts), 1)
    ms = 1e3 * statistics.median(time_calls(lambda: fwd_c(params, st.u_all, st.y_all, starts), repeats))
    return {"forward_ms": ms, "forward_compile_s": compile_s}


def _record(case: Case, config: Config, ready: TrainerCall, times: list[float], matmul: dict | None) -> dict:
    """The JSON-ready record of one timed case (see :func:`bench_case`)."""
    step_s = statistics.median(times) / 1e3
    rec = {"length": case.length, "mode": case.mode, "batch_size": case.batch_size, "repeats": case.repeats,
           "devices": ready.info["devices"], "compile_s": ready.compile_s, "lower_s": ready.programs.lower_s,
           "steps_per_call": ready.n, "step_ms": 1e3 * step_s, "step_ms_all": times,
           "memory": memory_report(ready.programs.step_fn)}
    rec.update(choose_flops(None, analytic_step_flops(config, case.batch_size)))
    rec["gflops_achieved"] = rec["flops"] / step_s / 1e9
    if matmul:
        rec["matmul_fraction"] = rec["gflops_achieved"] / matmul["gflops"]
    return rec


def bench_cases(cases: list[Case], *, key: jax.Array, matmul: dict | None = None, forward: bool = True,
                base: Config | None = None) -> list[dict]:
    """Compile the trainer's call of steps of every case (one length and batch, several modes), then
    time them alternately (``measure.time_alternately``: one call of each per round), so that the
    modes' ratios, which decide the mode table, are measured under one load; then the forward pass.

    Returns one JSON-ready record per case: ``length, mode, batch_size, repeats, compile_s, lower_s,
    step_ms`` (median), ``step_ms_all`` (every timed call, per step), ``steps_per_call, devices``,
    ``forward_ms``, ``forward_compile_s``, ``flops``, ``flops_source``, ``flops_analytic``,
    ``gflops_achieved``, ``matmul_fraction`` (when ``matmul`` is given) and ``memory``.
    """
    configs = [bench_config(c.length, c.batch_size, base).replace(mode=c.mode) for c in cases]
    ready = [trainer_call(cfg, key=jax.random.fold_in(key, i)) for i, cfg in enumerate(configs)]
    ms = time_alternately({i: r.call for i, r in enumerate(ready)}, max(c.repeats for c in cases),
                          {i: r.n for i, r in enumerate(ready)})
    out = []
    for i, (case, cfg, r) in enumerate(zip(cases, configs, ready)):
        rec = _record(case, cfg, r, ms[i], matmul)
        if forward:
            rec.update(_forward_ms(cfg, r, case.repeats))
        out.append(rec)
    return out


def bench_case(case: Case, *, key: jax.Array, matmul: dict | None = None, forward: bool = True,
               base: Config | None = None) -> dict:
    """:func:`bench_cases` of one case."""
    return bench_cases([case], key=key, matmul=matmul, forward=forward, base=base)[0]


# --------------------------------------------------------------------------- alternated comparisons

def doubling_lengths(lengths) -> list[int]:
    """The lengths of ``lengths`` that belong to a doubling pair ``(L, 2L)``, ascending."""
    have = set(int(n) for n in lengths)
    return sorted(n for n in have if 2 * n in have or (n % 2 == 0 and n // 2 in have))


def bench_doubling(lengths, *, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS, key: jax.Array,
                   base: Config | None = None) -> dict:
    """Step time against estimation length with all of ``lengths`` timed alternately (one call of
    each length per round, ``measure.time_alternately``), each in the mode ``auto`` picks there, so
    that the doubling ratios ``step(2L) / step(L)`` are measured under one load.

    Returns ``{"batch_size", "lengths", "modes" {L: mode}, "step_ms" {L: median}, "step_ms_all"
    {L: [ms, ...]}, "pairs": [{"length", "doubled", "ratio", "ratio_paired"}]}`` (keys ``str(L)``),
    one pair for every ``L`` whose double is in ``lengths``; ``ratio`` is the ratio of the medians.
    """
    lengths = doubling_lengths(lengths)
    modes = {n: resolve_mode("auto", n, batch_size) for n in lengths}
    steps = {n: trainer_call(bench_config(n, batch_size, base).replace(mode=modes[n]), key=jax.random.fold_in(key, n))
             for n in lengths}
    ms = time_alternately({n: s.call for n, s in steps.items()}, repeats, {n: s.n for n, s in steps.items()})
    del steps
    pairs = [{"length": n, "doubled": 2 * n, **ratio_stats(ms[2 * n], ms[n])} for n in lengths if 2 * n in ms]
    return {"batch_size": batch_size, "lengths": lengths, "modes": {str(n): m for n, m in modes.items()},
            "step_ms": {str(n): statistics.median(ms[n]) for n in lengths},
            "step_ms_all": {str(n): ms[n] for n in lengths}, "pairs": pairs}


def bench_multi(ks=MULTI_KS, *, length: int = 128, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS,
                key: jax.Array, mode: str | None = None, base: Config | None = None) -> dict:
    """Cost of ``K`` models trained together (``speed.trainer`` with ``k`` models, as ``train_many``
    runs them) against one model's step (as ``train`` runs it), for each ``K`` in ``ks``, in ``mode``
    (default: what ``auto`` picks at ``length`` for one model). For each ``K`` the two are timed
    alternately, ms a step, so each row's ratio is measured under one load.

    Returns ``{"length", "batch_size", "mode", "single_ms"`` (median of every single step timed),
    ``"rows": [{"k", "k_models_ms", "single_ms", "k_singles_ms", "ratio_to_one", "ratio_paired",
    "speedup_vs_singles", "compile_s", "batching", "devices", "split", "memory"}]}``.
    """
    mode = mode or resolve_mode("auto", length, batch_size)
    config = bench_config(length, batch_size, base).replace(mode=mode)
    single = trainer_call(config, key=key)
    rows, all_single = [], []
    for k in ks:
        ready = trainer_call(config, int(k), key=jax.random.fold_in(key, int(k)))
        ms = time_alternately({"one": single.call, "k": ready.call}, repeats, {"one": single.n, "k": ready.n})
        one_ms, k_ms = statistics.median(ms["one"]), statistics.median(ms["k"])
        r = ratio_stats(ms["k"], ms["one"])
        all_single += ms["one"]
        rows.append({"k": int(k), "k_models_ms": k_ms, "single_ms": one_ms, "k_singles_ms": k * one_ms,
                     "ratio_to_one": r["ratio"], "ratio_paired": r["ratio_paired"],
                     "speedup_vs_singles": k * one_ms / k_ms, "compile_s": ready.compile_s,
                     **{n: ready.info[n] for n in ("batching", "devices", "split")},
                     "memory": memory_report(ready.programs.step_fn)})
        del ready
    return {"length": length, "batch_size": batch_size, "mode": mode, "single_ms": statistics.median(all_single),
            "rows": rows}


def time_multi_step(config: Config, k: int, *, repeats: int = 10, key: jax.Array, order: str = "per_model",
                    batching: str = "auto") -> dict:
    """Time the trainer's call for ``k`` copies of ``config``: ``{"k", "batching", "devices", "split",
    "compile_s", "step_ms"`` (median of ``repeats`` calls, per step), ``"step_ms_all", "steps_per_call",
    "memory"}``."""
    ready = trainer_call(config, k, key=key, order=order, batching=batching)
    times = time_trainer(ready, repeats)
    return {"k": k, **{n: ready.info[n] for n in ("batching", "devices", "split")}, "compile_s": ready.compile_s,
            "step_ms": statistics.median(times), "step_ms_all": times, "steps_per_call": ready.n,
            "memory": memory_report(ready.programs.step_fn)}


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
    per_call = ref["step_ms"] / 1e3 * scale * ref.get("steps_per_call", 1)
    fwd = ref.get("forward_ms", 0.0) / 1e3 * scale
    compile_s = (ref["compile_s"] + ref.get("forward_compile_s", 0.0)) if same else \
        max(r["compile_s"] + r.get("forward_compile_s", 0.0) for r in timed)
    return compile_s + (WARMUP + 1 + repeats) * per_call + (repeats + 1) * fwd


def case_order(lengths, modes, batch_size: int, repeats: int) -> list[Case]:
    """The cases in the order they run: every ``(length, mode)`` in ascending length, at each length
    the mode ``auto`` picks there first (so a budget that allows little still times the mode training
    uses: the first case always runs)."""
    lengths = sorted(set(int(x) for x in lengths))
    return [Case(length, m, batch_size, repeats) for length in lengths
            for m in sorted(modes, key=lambda m: m != resolve_mode("auto", length, batch_size))]


def _check(lengths, modes, batch_size, repeats, budget_s) -> int:
    """The repeats a run uses; ``ValueError`` with one sentence for a bad argument."""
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
    return reps


def _run_cases(cases: list[Case], budget: Budget, key, matmul, forward, base, say) -> tuple[list, list]:
    """Every case that fits the budget, compiles included, each length's modes timed alternately
    (:func:`bench_cases`): ``(results, skipped)``. Under a budget the first case runs alone, whatever
    it costs, so that the others are estimated from it. ``say`` hears ``[i/n] L=... mode: ...``
    before and after each case."""
    results, skipped = [], []
    number = {c: i + 1 for i, c in enumerate(cases)}
    tag = lambda c: f"[{number[c]}/{len(cases)}] L={c.length} {c.mode}"
    groups = [[c for c in cases if c.length == length] for length in sorted({c.length for c in cases})]
    if budget.seconds is not None and cases:
        groups = [[cases[0]], groups[0][1:]] + groups[1:]
    for group in groups:
        fits = []
        for case in group:
            est = _estimate_case_s(results, case, case.repeats) + sum(_estimate_case_s(results, c, c.repeats)
                                                                      for c in fits)
            if results and not budget.allows(est):
                skipped.append({"length": case.length, "mode": case.mode, "estimate_s": est,
                                "reason": f"estimated {est:.0f} s, compiles included, would overrun the "
                                          f"{budget.seconds:g} s budget"})
                say(f"{tag(case)}: skipped (budget)")
            else:
                fits.append(case)
        for case in fits:
            say(f"{tag(case)}: compiling and timing" + (" (this length's modes alternately)" if len(fits) > 1 else ""))
        recs = bench_cases(fits, key=jax.random.fold_in(key, fits[0].length), matmul=matmul, forward=forward,
                           base=base) if fits else []
        for case, rec in zip(fits, recs):
            rec["auto_picks"] = resolve_mode("auto", rec["length"], rec["batch_size"])
            say(f"{tag(case)}: step {rec['step_ms']:.3g} ms ({rec['steps_per_call']} a call), "
                f"compile {rec['compile_s']:.1f} s")
        results += recs
    return results, skipped


def _header(dev: dict, lengths, modes, batch_size: int, reps: int, budget_s, matmul: dict, base) -> dict:
    model = bench_config(min(lengths), batch_size, base).to_dict()
    return {"schema": SCHEMA, "kind": "bench", "device": dev, "jax_version": jax.__version__,
            "model": {k: model[k] for k in ("n_state", "hidden_size", "hidden_layers", "prediction_length",
                                            "n_inputs", "n_targets", "smooth_q")},
            "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "batch_size": batch_size, "repeats": reps,
            "budget_s": budget_s, "lengths": sorted(set(int(x) for x in lengths)), "modes": list(modes),
            "matmul": matmul, "auto": {str(n): resolve_mode("auto", n, batch_size) for n in sorted(set(lengths))},
            "memory_note": ("xla_bytes: compiled.memory_analysis() argument + output + temp - alias; "
                            "device_peak_bytes: device.memory_stats()['peak_bytes_in_use'] (GPU, process "
                            "lifetime); process_peak_rss_bytes: resource.getrusage ru_maxrss (process lifetime)"),
            "paper": {"device": PAPER_A800["device"], "step_ms": {str(k): v for k, v in PAPER_A800["step_ms"].items()}}}


def run_bench(lengths=LENGTHS, modes=BENCH_MODES, *, batch_size: int = 1024, repeats: int | None = None,
              budget_s: float | None = None, seed: int = 0, forward: bool = True, multi_ks=(),
              multi_batch_size: int | None = None, reference: bool = True, doubling: bool = True,
              progress=None, base: Config | None = None, started: float | None = None) -> dict:
    """Benchmark every ``(length, mode)`` in :func:`case_order` at ``batch_size``; returns the
    results JSON object.

    With ``budget_s``, repeats default to :data:`BUDGET_REPEATS` and a case whose estimated time
    (from the cases already run, compiles included, linear in ``L``) would overrun the budget is
    skipped and listed under ``skipped`` with its estimate; only the first case runs whatever it
    costs. The budget counts from ``started`` (a ``time.perf_counter()`` value, e.g. the process
    start; default now). ``progress(message)`` is called before each case. ``base`` replaces Table
    IV's ``Config()`` as the model (e.g. a tiny one for tests). With ``reference``, the shortest
    length's ``auto`` step is also timed against the straightforward port (under ``"reference"``);
    with ``doubling``, the lengths that form doubling pairs once more, alternately (``"doubling"``);
    with ``multi_ks``, K models against one (``"multi"``).
    """
    say = progress or (lambda msg: None)
    reps = _check(lengths, modes, batch_size, repeats, budget_s)
    budget = Budget(budget_s) if started is None else Budget(budget_s, started)
    key = jax.random.key(seed)
    dev = sharding.device_info()
    say(f"device: {dev['name']} ({dev['platform']}, {dev['count']} device(s))")
    say("matmul rate: 2048 x 2048 float32")
    matmul = matmul_gflops(2048, repeats=max(3, min(reps, 10)))
    results, skipped = _run_cases(case_order(lengths, modes, batch_size, reps), budget, key, matmul, forward, base, say)
    out = {**_header(dev, lengths, modes, batch_size, reps, budget_s, matmul, base), "results": results,
           "skipped": skipped}
    _extras(out, budget, key, reps, base, say, reference=reference, doubling=doubling, multi_ks=multi_ks,
            multi_batch_size=multi_batch_size)
    out["wall_s"] = budget.elapsed()
    out["targets"] = targets_report(out)
    return out


def _extras(out: dict, budget: Budget, key, reps: int, base, say, *, reference, doubling, multi_ks,
            multi_batch_size) -> None:
    """The alternated comparisons of :func:`run_bench` that fit its budget, into ``out``."""
    results, batch_size, short = out["results"], out["batch_size"], min(out["lengths"])

    def extra(name: str, what, est: float, message: str, run) -> None:
        if budget.allows(est) or not results:
            say(message)
            out[name] = run()
        else:
            out["skipped"].append({name: what, "estimate_s": est,
                                   "reason": f"estimated {est:.0f} s, compiles included, would overrun the budget"})

    if reference and results:
        extra("reference", short, _estimate_reference_s(results, short, reps),
              f"reference port: L = {short}, against the {resolve_mode('auto', short, batch_size)} step",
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


def _estimate_reference_s(results: list[dict], length: int, repeats: int) -> float:
    """Seconds ``reference.bench_reference`` will take: the port taken as 8 times the best step at
    ``length``, two compiles as the slowest there."""
    here = [r for r in results if r["length"] == length] or results
    best = min(r["step_ms"] for r in here) / 1e3
    return 2 * max(r["compile_s"] for r in here) + (WARMUP + repeats) * 9 * best


def _estimate_doubling_s(results: list[dict], lengths, repeats: int) -> float:
    """Seconds :func:`bench_doubling` will take: every length's best step and slowest compile as measured."""
    by = {}
    for r in results:
        if r["length"] in lengths:
            best, comp = by.get(r["length"], (math.inf, 0.0))
            per_call = r["step_ms"] / 1e3 * r.get("steps_per_call", 1)
            by[r["length"]] = (min(best, per_call), max(comp, r["compile_s"]))
    return sum(comp + (WARMUP + 1 + repeats) * call for call, comp in by.values())


def _estimate_multi_s(results: list[dict], ks, batch_size: int, repeats: int) -> float:
    serial = [r for r in results if r["mode"] == "serial"] or results
    if not serial:
        return 0.0
    ref = min(serial, key=lambda r: r["length"])
    per = ref["step_ms"] / 1e3 * batch_size / ref["batch_size"]
    return sum((WARMUP + repeats) * per * (k + k) + 2 * ref["compile_s"] for k in ks)
