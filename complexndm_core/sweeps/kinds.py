"""A sweep kind (:class:`SweepKind`: what it varies, its seeds and chunk, how it is read), the
budgets and the regimes that set its config.

A budget is a preset of :mod:`complexndm_core.training.presets` (``BUDGETS``): ``default`` is the
learn recipe's plan with the sweeps' rule (``SWEEP_RULE``) for the data's training windows
(``num_samples = 0``: every window); ``paper`` is ``Config()`` itself (Table IV, for a GPU);
``tiny`` is for tests. A regime is one word
that says what the eigenvalues may do, set as if the user had set it, so that the recipe plans the
rest around it and the two regimes differ in nothing else:

* ``prior``: the eigenvalues at a tenth of the rate of the rest (``eigen_lr_scale = 0.1``). They stay
  on their ring, and the ring is the model's memory and its dynamics: a ring that forgets over the
  window ([0, 0.5]: ``0.5^128``) or turns through radians over it (large phases) does worse, as in
  the paper's Table II. A tenth rather than the paper's single rate because, with the learn
  recipe's exact start, both converge, but only at a tenth do the eigenvalues stay in their wedge
  and the table keep the paper's orderings (``docs/recipe.md``, "The prior regime's rate").
* ``learn``: the recipe's own choice, the eigenvalues at ``recipe.EIGEN_LR_SCALE`` times the rate of
  the rest. Training moves them to where the motor's dynamics are and repairs a poor ring.

Seeds: 8 for Table II and 16 for Fig. 9. Both are paired: a seed's models have the same
initialisation draws and batch order in every cell and at either ``Q`` (``multi.train_many`` draws
them from the model's ``seed``), so cells are compared seed by seed (the smallest one-sided
Wilcoxon signed-rank p of 8 pairs is 1/256). ``docs/paper.md`` has both regimes' Table II and
Fig. 9 as committed in ``results/sweeps/``, with the commands.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from complexndm_core.model.config import Config
from complexndm_core.sweeps.drift import drift_claim
from complexndm_core.sweeps.paper import PHASES_PI, QS, RINGS, paper_fig9, paper_table2
from complexndm_core.sweeps.summaries import (
    convergence,
    smooth_q_lines,
    smooth_q_summary_all,
    table2_lines,
    table2_summary,
)
from complexndm_core.training import recipe
from complexndm_core.training.presets import budget as budget_preset

PRIOR_EIGEN_LR_SCALE = 0.1          # the prior regime's eigenvalue rate: a tenth of the rest's (see the module docstring)


# A regime: the fields it sets, as if the user had set them (the recipe plans the rest around them).
REGIMES = {"prior": {"eigen_lr_scale": PRIOR_EIGEN_LR_SCALE}, "learn": {}}


REGIME_HELP = {
    "prior": f"the learn recipe's plan with the eigenvalues at {PRIOR_EIGEN_LR_SCALE:g}x the rate of the rest, so that "
             "they stay near their initial ring and the ring decides",
    "learn": f"the learn recipe's plan: the eigenvalues at {recipe.EIGEN_LR_SCALE:g}x the rate of the rest, so that "
             "training moves them to where the motor's dynamics are",
}


def check_regime(regime: str) -> None:
    if regime not in REGIMES:
        raise ValueError(f"regime must be one of {', '.join(REGIMES)} (got {regime!r})")


def data_config(budget: str = "default", **changes) -> Config:
    """The fields of a budget (``presets.BUDGETS``) that shape its data (``num_samples``, ``L``, ``P``,
    ...) on ``Config()``, before any recipe: what :func:`experiment.prepare_data` needs to count the
    training windows."""
    return Config().replace(**{**budget_preset(budget).fields, **changes})


def budget_plan(budget: str, n_windows: int, regime: str = "learn", **changes) -> recipe.Plan:
    """The plan (:meth:`presets.Preset.plan`) of ``budget`` in ``regime`` for ``n_windows`` training
    windows: the budget's fields, the regime's and ``changes`` (explicit flags) count as set by the user."""
    check_regime(regime)
    return budget_preset(budget).plan(n_windows, **{**REGIMES[regime], **changes})


def budget_config(budget: str = "default", n_windows: int | None = None, regime: str = "learn", **changes) -> Config:
    """The configuration :func:`budget_plan` gives; ``n_windows`` may be left out for a budget of the
    paper recipe (which keeps every value as given)."""
    if n_windows is None:
        if budget_preset(budget).recipe != "paper":
            raise ValueError(f"the {budget} budget's plan needs the number of training windows")
        check_regime(regime)
        return data_config(budget, **{**REGIMES[regime], **changes})
    return budget_plan(budget, n_windows, regime, **changes).config


def _seeds(seeds) -> list[int]:
    seeds = [int(seeds)] if isinstance(seeds, (int, np.integer)) else [int(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    return seeds


def seed_list(n: int, first: int = 0) -> list[int]:
    """``n`` seeds ``first, first + 1, ...``; ``n`` must be at least 1."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"--seeds must be a positive integer (got {n!r})")
    return list(range(first, first + n))


def table2_configs(base: Config, seeds) -> list[tuple[Config, dict]]:
    """One config per seed, phase and ring, seed-major, with its labels ``{seed, phase_pi, r_min, r_max}``."""
    out = []
    for seed in _seeds(seeds):
        for phase in PHASES_PI:
            for lo, hi in RINGS:
                out.append((base.replace(seed=seed, max_phase=phase * math.pi, r_min=lo, r_max=hi),
                            {"seed": seed, "phase_pi": phase, "r_min": lo, "r_max": hi}))
    return out


def smooth_q_configs(base: Config, seeds, qs=QS) -> list[tuple[Config, dict]]:
    """One config per seed and ``Q`` (the ring stays the base's, Table IV), labels ``{seed, smooth_q}``."""
    return [(base.replace(seed=seed, smooth_q=float(q)), {"seed": seed, "smooth_q": float(q)})
            for seed in _seeds(seeds) for q in qs]


@dataclass(frozen=True)
class SweepKind:
    """One of the paper's experiments: what it varies, its default seeds and chunk, and how it is read."""
    name: str
    varied: tuple                                   # Config fields the sweep sets itself
    seeds: int                                      # default number of seeds
    chunk: int                                      # default models trained together
    configs: Callable                               # (base, seeds) -> [(config, labels)]
    summarise: Callable                             # models -> the summary fields of results.json
    paper: Callable                                 # () -> the paper's numbers
    lines: Callable                                 # results -> the table's lines of format_summary


# Chunks: 32 models a step (Table II's 96 in 3 chunks) and Fig. 9's 8 seed pairs: at batch 16 on a
# CPU a step of many models costs little more than one of a few (`complexndm bench --multi 12 24 60`).
TABLE2 = SweepKind("table2", ("seed", "r_min", "r_max", "max_phase"), 8, 32, table2_configs,
                   table2_summary, paper_table2, table2_lines)


SMOOTH_Q = SweepKind("smooth-q", ("seed", "smooth_q"), 16, 16, smooth_q_configs,
                     smooth_q_summary_all, paper_fig9, smooth_q_lines)


KINDS = {k.name: k for k in (TABLE2, SMOOTH_Q)}


SWEEPS = tuple(KINDS)


DEFAULT_SEEDS = {k.name: k.seeds for k in KINDS.values()}


DEFAULT_CHUNKS = {k.name: k.chunk for k in KINDS.values()}


def sweep_kind(name: str) -> SweepKind:
    """The :class:`SweepKind` called ``name``; ``ValueError`` naming the choices otherwise."""
    if name not in KINDS:
        raise ValueError(f"sweep must be one of {', '.join(KINDS)} (got {name!r})")
    return KINDS[name]


def paper_reference(kind: str) -> dict:
    """The paper's numbers of a sweep (:func:`paper_table2`, :func:`paper_fig9`)."""
    return sweep_kind(kind).paper()


def summarise(kind: str, models: list[dict]) -> dict:
    """The kind's summary, the drift claim, the convergence and the paper's numbers."""
    k = sweep_kind(kind)
    return {**k.summarise(models), "drift": drift_claim(models), "convergence": convergence(models),
            "paper": k.paper()}
