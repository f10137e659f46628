"""How long a training run will take on this machine: the plan that will run, times what this machine
measured. No Streamlit here; the Train page shows :meth:`Estimate.describe`.

    wall = load + compile + short steps x short step + whole steps x step + evaluation

* the steps are the plan's (``recipe.plan`` on the windows the run's data gives);
* the step time and the compile come from the newest finished run of the same *step shape*
  (:data:`STEP_FIELDS` and the resolved mode): its training time over its steps (validations
  included; the short epochs' steps, where its plan had some, taken as it had them). Without such a
  run the Speed benchmark's step at the same batch, length and mode gives the step, and its compile
  (a cold one: the benchmark does not share the training program);
* the compile: JAX's persistent compilation cache (``sharding.use_compile_cache``) keeps every
  program compiled here, so a shape trained before compiles *warm* (the run summary's
  ``compile_cache`` is ``hit``): the newest warm compile measured, of this shape or else of any.
  Before any warm compile is measured, the shape's tracing and lowering (``lower_s``, what a cache
  hit still pays). A shape never trained compiles *cold*: its cold compile, else the newest cold
  compile of a run with the same mode;
* load and evaluation (the final test metrics and both baselines) from the newest finished run on
  the same data source (``load_s`` in its data.json; ``wall_s - compile_s - train_s``), the
  evaluation from one that compiled as this run will (warm or cold), where there is one; a warm run
  with only cold evaluations measured takes a cold one times that run's ``lower_s / compile_s``, the
  share of a compile that a cache hit still pays (the evaluation compiles its estimator too).

A part with no measurement is ``None`` and named in the text rather than guessed.
"""
from __future__ import annotations

from dataclasses import dataclass

from complexndm_core import runs
from complexndm_core.common import files
from complexndm_core.model.config import Config
from complexndm_core.model.recurrence import resolve_mode
from complexndm_core.training import recipe

MIN_TIMED_STEPS = 50      # a run with fewer steps times its first steps' overhead, not a step
STEP_FIELDS = ("batch_size", "estimation_length", "prediction_length", "n_state", "hidden_size", "hidden_layers",
               "short_epochs", "short_length")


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

    def describe(self) -> str:
        """One line: the total and each part with what measured it."""
        if self.step_ms is None:
            return ("Expected duration: no step time measured here yet for this batch size, length, mode and "
                    "model size (train once, or run the Speed page's benchmark).")
        train_s = self.steps * self.step_ms.seconds / 1000.0
        parts = [f"{self.steps:,} steps × {self.step_ms.seconds:.1f} ms ({self.step_ms.source}) = "
                 f"{recipe.duration(train_s)}"]
        kind = "warm, from the compilation cache" if self.warm else "cold"
        parts.append(f"compile {recipe.duration(self.compile.seconds)} ({kind}; {self.compile.source})"
                     if self.compile else "the compile (not measured here yet)")
        for name, p in (("loading", self.load), ("evaluation", self.evaluate)):
            parts.append(f"{name} {recipe.duration(p.seconds)} ({p.source})" if p else f"{name} (not measured yet)")
        total = self.total_s
        head = f"Expected duration: about **{recipe.duration(total)}**" if total is not None else "Expected duration"
        return f"{head}: " + " + ".join(parts) + "."


def step_key(config: Config) -> tuple:
    """What decides a training step's time and program: :data:`STEP_FIELDS` and the resolved mode."""
    return tuple(getattr(config, f) for f in STEP_FIELDS) + (resolve_mode(config.mode, config.estimation_length),)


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


def estimate(config: Config, steps: int, data_source: str, runs_root, bench: list, cache_on: bool) -> Estimate:
    """The :class:`Estimate` of a run of ``config`` (the plan's) taking ``steps`` steps on
    ``data_source`` (``data.json``'s ``source``), from the runs under ``runs_root``, the Speed
    benchmark results ``bench`` (``bench_jobs.bench_results()``) and whether the compilation cache
    is on (``cache_on``)."""
    key, mode = step_key(config), resolve_mode(config.mode, config.estimation_length)
    done = _finished(runs_root)
    same = [(r, s) for r, c, s in done if step_key(c) == key]
    name = lambda r: f"run {r.path.name}"

    step_ms = next((Part(float(s["step_ms"]), name(r)) for r, s in same
                    if s.get("step_ms") and s.get("steps", 0) >= MIN_TIMED_STEPS), None)
    bench_compile = None
    if step_ms is None:
        for path, res in bench:
            if res.get("batch_size") != config.batch_size or res.get("model", {}).get("n_state") != config.n_state:
                continue
            for r in res.get("results", []):
                if r.get("length") == config.estimation_length and r.get("mode") == mode and r.get("step_ms"):
                    step_ms = Part(float(r["step_ms"]), f"the speed benchmark {path.name}")
                    bench_compile = Part(float(r["compile_s"]), f"the speed benchmark {path.name}")
                    break
            if step_ms is not None:
                break

    compiles = [(r, c, s) for r, c, s in done if s.get("compile_s") is not None]
    warm = cache_on and bool(same)
    if warm:
        hits = [(r, c, s) for r, c, s in compiles if s.get("compile_cache") == "hit"]
        pick = next(((r, s) for r, c, s in hits if step_key(c) == key), None) or \
            next(((r, s) for r, c, s in hits), None)
        compile_ = Part(float(pick[1]["compile_s"]), name(pick[0])) if pick else None
        if compile_ is None:                        # no warm compile measured yet: what a hit still pays
            r, s = same[0]
            compile_ = (Part(float(s["lower_s"]), f"the tracing and lowering of run {r.path.name}")
                        if s.get("lower_s") is not None else
                        Part(float(s["compile_s"]), name(r) + ", a cold compile; warm is faster"))
            warm = s.get("lower_s") is not None
    else:
        pick = next(((r, s) for r, s in same if s.get("compile_s") is not None and s.get("compile_cache") != "hit"),
                    None)                         # the cache is off: this shape's cold compile
        label = name
        if pick is None:
            pick = next(((r, s) for r, c, s in compiles
                         if s.get("compile_cache") != "hit" and s.get("mode") == mode
                         and (c.short_epochs > 0) == (config.short_epochs > 0)), None)
            label = lambda r: f"run {r.path.name} of another shape"
        compile_ = Part(float(pick[1]["compile_s"]), label(pick[0])) if pick else bench_compile

    on_data = [(r, s) for r, c, s in done if _source(r) == data_source]
    load = next((Part(float(info["load_s"]), name(r)) for r, s in on_data
                 if isinstance(info := _data(r), dict) and info.get("load_s") is not None), None)
    # the evaluation compiles its estimator too: from a run that compiled as this one will (warm or cold)
    timed = [(r, s) for r, s in on_data if not s.get("stopped") and s.get("wall_s") and s.get("train_s")]
    alike = [(r, s) for r, s in timed if (s.get("compile_cache") == "hit") == warm]
    evaluate = next((Part(_evaluation_s(s), name(r)) for r, s in alike or timed), None)
    if evaluate is not None and warm and not alike:   # only cold evaluations measured: a hit pays its lowering share
        r, s = timed[0]
        if s.get("lower_s") is not None and s.get("compile_s"):
            share = min(1.0, float(s["lower_s"]) / float(s["compile_s"]))
            evaluate = Part(evaluate.seconds * share, f"{name(r)}, a cold evaluation x its lowering share {share:.2f}")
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
