"""How long a training run will take on this machine: the plan that will run, times what this machine
measured. The Train page, the plan line and the grid page show :meth:`Estimate.describe`.

    wall = load + compile + steps x step + evaluation

* the steps are the plan's (``recipe.plan`` on the windows the run's data gives);
* the step time and the compile come from the newest finished run of the same *step shape*
  (:data:`STEP_FIELDS` and the resolved mode): its training time over its steps (validations
  included; the short epochs' steps, where its plan had some, taken as it had them). Without such a
  run, a Speed benchmark's step at the same batch, length and mode, and its compile; without one,
  the measured table shipped with the code (``recurrence.mode_table``: every mode's step and
  compile at the lengths and batches ``complexndm bench --write-table`` measured), for the plan's
  whole-window and short-epoch steps (:func:`table_steps`);
* the compile: JAX's persistent compilation cache (``sharding.use_compile_cache``) keeps every
  program compiled here, so a shape trained before compiles *warm* (the run summary's
  ``compile_cache`` is ``hit``): the newest warm compile measured, of this shape or else of any.
  Before any warm compile is measured, the shape's tracing and lowering (``lower_s``, what a cache
  hit still pays). A shape never trained compiles *cold*: its cold compile, else the newest cold
  compile of a run with the same mode, else the table's;
* load and evaluation (the final test metrics and both baselines) from the newest finished run on
  the same data source (``start_s + load_s`` in its data.json: the process's start and the data;
  ``wall_s - compile_s - train_s``), the
  evaluation from one that compiled as this run will (warm or cold), where there is one; a warm run
  with only cold evaluations measured takes a cold one times that run's ``lower_s / compile_s``;
  without a run, the table's measured whole run (``run`` in ``mode_table.json``: loading per bench
  hour and the evaluation, from ``complexndm bench --calls``).

A part with no measurement is ``None`` and named in the text rather than guessed.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax

from complexndm_core import runs
from complexndm_core.common import files
from complexndm_core.model.config import Config
from complexndm_core.model.recurrence import nearest_entry, resolve_mode, table_rows
from complexndm_core.training import recipe

MIN_TIMED_STEPS = 50      # a run with fewer steps times its first steps' overhead, not a step
STEP_FIELDS = ("batch_size", "estimation_length", "prediction_length", "n_state", "hidden_size", "hidden_layers",
               "short_epochs", "short_length")
TABLE = "the measured table (mode_table.json)"


@dataclass(frozen=True)
class Part:
    seconds: float
    source: str                # what measured it, e.g. "run 20261217-120000-a1b2c3"


@dataclass(frozen=True)
class Estimate:
    steps: int                 # the plan's total steps
    step_ms: Part | None       # ms a step (validations included)
    compile: Part | None       # seconds to compile (warm or cold, see ``warm``)
    warm: bool                 # the compile is expected from the cache
    load: Part | None          # seconds to load the data
    evaluate: Part | None      # seconds of the final evaluation with both baselines

    @property
    def total_s(self) -> float | None:
        """Seconds from Start to the end, ``None`` without a step time or a compile."""
        if self.step_ms is None or self.compile is None:
            return None
        rest = sum(p.seconds for p in (self.load, self.evaluate) if p is not None)
        return self.steps * self.step_ms.seconds / 1000.0 + self.compile.seconds + rest

    def describe(self, markdown: bool = True) -> str:
        """One line: the total and each part with what measured it (the total in bold where
        ``markdown``)."""
        if self.step_ms is None:
            return ("Expected duration: no step time measured here yet for this batch size, length, mode and "
                    "model size (train once, or run the Speed page's benchmark).")
        train_s = self.steps * self.step_ms.seconds / 1000.0
        ms = self.step_ms.seconds
        per = f"{ms:.1f}" if ms >= 10 else f"{ms:.2f}"
        parts = [f"{self.steps:,} steps × {per} ms ({self.step_ms.source}) = {recipe.duration(train_s)}"]
        kind = "warm, from the compilation cache" if self.warm else "cold"
        parts.append(f"compile {recipe.duration(self.compile.seconds)} ({kind}; {self.compile.source})"
                     if self.compile else "the compile (not measured here yet)")
        for name, p in (("loading", self.load), ("evaluation", self.evaluate)):
            parts.append(f"{name} {recipe.duration(p.seconds)} ({p.source})" if p else f"{name} (not measured yet)")
        total = self.total_s
        bold = "**" if markdown else ""
        head = "Expected duration" if total is None else f"Expected duration: about {bold}{recipe.duration(total)}{bold}"
        return f"{head}: " + " + ".join(parts) + "."


def step_mode(config: Config) -> str:
    """The recurrence mode a one-model run of ``config`` resolves (``auto`` at its length and batch)."""
    return resolve_mode(config.mode, config.estimation_length, config.batch_size)


def step_key(config: Config) -> tuple:
    """What decides a training step's time and program: :data:`STEP_FIELDS` and the resolved mode."""
    return tuple(getattr(config, f) for f in STEP_FIELDS) + (step_mode(config),)


def _finished(runs_root) -> list[tuple[runs.Run, Config, dict]]:
    """``(run, config, summary)`` of every run under ``runs_root`` with a summary, newest first."""
    out = []
    for run in runs.list_runs(runs_root):
        try:
            summary = run.summary()
            if summary and summary.get("steps"):
                out.append((run, run.config(), summary))
        except files.CheckpointError:          # a malformed run measures nothing (its page says why)
            continue
    return out


def _table_step(config: Config, length: int, platform: str | None = None) -> tuple[float, float, dict] | None:
    """``(ms a step, cold compile s, entry)`` of ``config``'s resolved mode at ``length`` from the
    table's nearest entry, its step scaled by ``length / L_entry``; ``None`` without an entry."""
    platform = platform or jax.default_backend()
    entry = nearest_entry(length, config.batch_size, platform)
    mode = resolve_mode(config.mode, length, config.batch_size, platform)
    if entry is None or mode not in entry.get("step_ms", {}):
        return None
    return entry["step_ms"][mode] * length / entry["length"], entry.get("compile_s", {}).get(mode, 0.0), entry


def table_steps(config: Config, steps: int, platform: str | None = None) -> tuple[Part, Part] | None:
    """``(ms a step, cold compile)`` of a one-model run of ``config`` taking ``steps`` steps, from the
    measured table: the short epochs' steps at ``short_length`` and the rest at the estimation
    length, averaged over the steps, times the trainer's own share (:func:`trainer_ratio`); the
    cold compile of every program of the table's measured run (its steps, short steps and
    estimators) where it compiled cold, else of the two step programs. ``None`` without entries."""
    bare = _bare_steps(config, steps, platform)
    if bare is None:
        return None
    ms, compile_s, where = bare
    ratio = trainer_ratio(platform)
    step_where = where if ratio == 1.0 else f"{where}, x {ratio:.2f} for the trainer's records ({TABLE}'s run)"
    run = _table_row(platform).get("run") or {}
    if run.get("compile_cache") in ("miss", "off") and run.get("compile_s"):   # every program of a whole run, cold
        return Part(ms * ratio, step_where), Part(float(run["compile_s"]), f"{TABLE}, {run.get('what')}, cold")
    return Part(ms * ratio, step_where), Part(compile_s, where + ", a cold compile")


def trainer_ratio(platform: str | None = None) -> float:
    """A step in the trainer's whole run (the table's ``run``: its records, callbacks and host reads)
    over the table's bare step of the same plan; 1 where the table has no such run."""
    run = _table_row(platform).get("run") or {}
    if not (run.get("step_ms") and run.get("steps") and isinstance(run.get("config"), dict)):
        return 1.0
    try:
        bare = _bare_steps(Config.from_dict(run["config"]), int(run["steps"]), platform)
    except (TypeError, ValueError):
        return 1.0
    return float(run["step_ms"]) / bare[0] if bare and bare[0] > 0 else 1.0


def _bare_steps(config: Config, steps: int, platform: str | None) -> tuple[float, float, str] | None:
    """``(ms a step, cold compile s, where)`` from the table's entries alone (see :func:`table_steps`)."""
    whole = _table_step(config, config.estimation_length, platform)
    if whole is None:
        return None
    short_steps = config.short_epochs * (steps // max(config.epochs, 1))
    short = _table_step(config, config.short_length, platform) if short_steps else None
    ms = (whole[0] * (steps - short_steps) + (short[0] * short_steps if short else 0.0)) / max(steps, 1)
    compile_s = whole[1] + (short[1] if short else 0.0)
    e = whole[2]
    return ms, compile_s, f"{TABLE} at L = {e['length']}, batch {e['batch']}"


def _bench_step(config: Config, mode: str, bench: list) -> tuple[Part, Part] | None:
    """``(ms a step, its compile)`` of a Speed benchmark result at the run's batch, length and mode."""
    for path, res in bench:
        if res.get("batch_size") != config.batch_size or res.get("model", {}).get("n_state") != config.n_state:
            continue
        for r in res.get("results", []):
            if r.get("length") == config.estimation_length and r.get("mode") == mode and r.get("step_ms"):
                where = f"the speed benchmark {path.name}"
                return Part(float(r["step_ms"]), where), Part(float(r["compile_s"]), where)
    return None


def _warm_compile(key: tuple, same: list, compiles: list) -> tuple[Part | None, bool]:
    """The compile of a shape trained before, from the cache: ``(part, warm)``."""
    name = lambda r: f"run {r.path.name}"
    hits = [(r, c, s) for r, c, s in compiles if s.get("compile_cache") == "hit"]
    pick = next(((r, s) for r, c, s in hits if step_key(c) == key), None) or next(((r, s) for r, c, s in hits), None)
    if pick:
        return Part(float(pick[1]["compile_s"]), name(pick[0])), True
    r, s = same[0]                              # no warm compile measured yet: what a hit still pays
    if s.get("lower_s") is not None:
        return Part(float(s["lower_s"]), f"the tracing and lowering of run {r.path.name}"), True
    return Part(float(s["compile_s"]), name(r) + ", a cold compile; warm is faster"), False


def _cold_compile(config: Config, mode: str, same: list, compiles: list) -> Part | None:
    """The compile of a shape never trained (or with the cache off): this shape's cold compile, else
    the newest cold compile of a run with the same mode and short epochs."""
    pick = next(((r, s) for r, s in same if s.get("compile_s") is not None and s.get("compile_cache") != "hit"), None)
    if pick is not None:
        return Part(float(pick[1]["compile_s"]), f"run {pick[0].path.name}")
    pick = next(((r, s) for r, c, s in compiles if s.get("compile_cache") != "hit" and s.get("mode") == mode
                 and (c.short_epochs > 0) == (config.short_epochs > 0)), None)
    return Part(float(pick[1]["compile_s"]), f"run {pick[0].path.name} of another shape") if pick else None


def _load_and_evaluate(data_source: str, done: list, warm: bool) -> tuple[Part | None, Part | None]:
    """Loading and the final evaluation, from the newest finished runs on ``data_source``."""
    name = lambda r: f"run {r.path.name}"
    on_data = [(r, s) for r, c, s in done if _source(r) == data_source]
    load = next((Part(float(info["load_s"]) + float(info.get("start_s") or 0.0), name(r)) for r, s in on_data
                 if isinstance(info := _data(r), dict) and info.get("load_s") is not None), None)
    # from a run that compiled as this one will (warm or cold), else any: the evaluation's own
    # arithmetic (the test estimates, both baselines) is most of it, whether its program was cached or not
    timed = [(r, s) for r, s in on_data if not s.get("stopped") and s.get("wall_s") and s.get("train_s")]
    alike = [(r, s) for r, s in timed if (s.get("compile_cache") == "hit") == warm]
    evaluate = next((Part(_evaluation_s(s), name(r)) for r, s in alike or timed), None)
    return load, evaluate


def _table_run(config: Config, data_info: dict | None, platform: str | None = None) -> tuple[Part | None, Part | None]:
    """Loading and evaluation from the table's measured whole run (``run`` in ``mode_table.json``):
    the bench's loading scaled by its hours, the evaluation as measured."""
    row = _table_row(platform)
    run = row.get("run") if isinstance(row, dict) else None
    if not run:
        return None, None
    where = f"{TABLE}, {run.get('what', 'a measured run')}"
    hours = (data_info or {}).get("bench_hours")
    load = (Part(float(run.get("start_s", 0.0)) + float(run["load_s_per_hour"]) * float(hours), where)
            if hours and (data_info or {}).get("source") == "synthetic" and run.get("load_s_per_hour") else None)
    evaluate = Part(float(run["evaluate_s"]), where) if run.get("evaluate_s") is not None else None
    return load, evaluate


def _table_row(platform: str | None = None) -> dict:
    """The raw ``mode_table.json`` row of ``platform`` (its entries, ``measured_on`` and ``run``)."""
    return table_rows().get(platform or jax.default_backend(), {})


def estimate(config: Config, steps: int, data_source: str, runs_root, bench: list, cache_on: bool,
             data_info: dict | None = None) -> Estimate:
    """The :class:`Estimate` of a run of ``config`` (the plan's) taking ``steps`` steps on
    ``data_source`` (``data.json``'s ``source``; ``data_info``: the whole record, for the table's
    loading time), from the runs under ``runs_root``, the Speed benchmark results ``bench``
    (``[(path, results)]``) and whether the compilation cache is on (``cache_on``)."""
    key, mode = step_key(config), step_mode(config)
    done = _finished(runs_root)
    same = [(r, s) for r, c, s in done if step_key(c) == key]
    step_ms = next((Part(float(s["step_ms"]), f"run {r.path.name}") for r, s in same
                    if s.get("step_ms") and s.get("steps", 0) >= MIN_TIMED_STEPS), None)
    fallback = None if step_ms is not None else (_bench_step(config, mode, bench) or table_steps(config, steps))
    if fallback is not None:
        step_ms = fallback[0]
    compiles = [(r, c, s) for r, c, s in done if s.get("compile_s") is not None]
    warm = cache_on and bool(same)
    if warm:
        compile_, warm = _warm_compile(key, same, compiles)
    else:
        compile_ = _cold_compile(config, mode, same, compiles) or (fallback[1] if fallback else None)
    load, evaluate = _load_and_evaluate(data_source, done, warm)
    if load is None or evaluate is None:
        t_load, t_eval = _table_run(config, data_info or {"source": data_source})
        load, evaluate = load or t_load, evaluate or t_eval
    return Estimate(steps=steps, step_ms=step_ms, compile=compile_, warm=warm, load=load, evaluate=evaluate)


def _evaluation_s(summary: dict) -> float:
    """Seconds of a run's final evaluation (test metrics, both baselines, its estimator's compile)."""
    return max(0.0, float(summary["wall_s"]) - float(summary["compile_s"]) - float(summary["train_s"]))


def _data(run: runs.Run) -> dict | None:
    try:
        return run.data_info()
    except files.CheckpointError:
        return None


def _source(run: runs.Run) -> str | None:
    info = _data(run)
    return info.get("source") if info else None
