"""Training recipes: which batch size, epochs and learning rate a run gets for what its user set.

``Config()`` is the paper's recipe (Table IV: batch 1024, 300 epochs, peak lr 2e-4), sized for its
~58,000 steps (200k windows of 185 h, 300 epochs): the ``paper`` recipe keeps it.

The ``learn`` recipe (the CLI's and the app's default) fills in every optimisation field the user
did not set:

* ``epochs``: :data:`LEARN_EPOCHS` (5);
* ``batch_size``: the largest power of two in ``[MIN_BATCH, MAX_BATCH]`` = [2, 1024] that still
  gives at least :data:`TARGET_STEPS` (14,400) steps over the run, ``n_windows * epochs / batch >=
  14400`` (2 when no batch reaches it);
* ``peak_lr``: ``LR_16 * sqrt(batch / 16)`` with ``LR_16 = 1e-2``, at most :data:`MAX_LR`
  (square-root scaling of Adam's rate with the batch: 3.5e-3 at batch 2);
* ``scale_fu_init``: on (the LRU's scaled input start);
* ``eigen_lr_scale``: :data:`EIGEN_LR_SCALE` (10): the eigenvalues' parameters ``v_log`` and
  ``theta_log`` learn at 10x the rate of the rest, without weight decay;
* ``short_epochs``: ``min(2, epochs // 2)`` (:func:`learn_short_epochs`) when
  ``L >= 2 * short_length``: the first epochs train on each window's first :data:`SHORT_LENGTH` (8)
  steps, with their own warm-up and cosine decay; the whole-window epochs then start from them with
  a fresh AdamW state and their own warm-up and decay (``train``).

* ``exact_start``: :data:`LEARN_START` (``offset``): the estimate is ``y_0 + Re(C (x_t - x_0))``,
  so every window starts at its measured temperature (``model.exact_start``);
* ``loss_weights``: :data:`LEARN_WEIGHTS` (``persistence_sqrt``): each target's loss over
  persistence's RMSE on the training windows (``baselines.loss_weights``).

Everything the user set is kept as given (a run with both epochs and batch set can still be
short: :func:`plan` warns below :data:`MIN_STEPS`, 1,800, the fewest that learned on the bench).

The table below and the next one are the measurements behind the first rule, from when it aimed at
1,800 steps from batch 16 (``MIN_STEPS``); "Why 14,400 steps of batch 2" says why it now aims at
8x as many.

bench  batch   steps  peak lr  scale_fu_init  test RMSE   against persistence
=====  ======  =====  =======  =============  ==========  ====================
bench  1024    27     2e-4     off            77.9 K      12.7x (the paper's)
bench  64      450    3e-3     on             6.53 K      1.06x
bench  64      450    1e-2     on             6.13 K      1.00x
bench  64      450    3e-2     on             5.43 K      0.88x
bench  64      450    1e-1     on             8.17 K      1.33x
bench  16      1,803  3e-3     on             3.97 K      0.65x
bench  16      1,803  1e-2     on             1.30 K      0.21x
bench  16      1,803  3e-2     on             1.03 K      0.17x
other  16      2,151  1e-2     on             1.13 K      0.21x
other  16      2,151  1e-2     off            3.65 K      0.68x
=====  ======  =====  =======  =============  ==========  ====================

* At a fixed number of epochs the step count decides, not the rate: no rate makes 450 steps learn,
  and 1,800 steps of batch 16 do. A batch-16 step costs about as much as a batch-64 one on a CPU
  (~20-25 ms alone at L = 128), so the smaller batch buys steps almost for free.
* ``LR_16`` = 1e-2 is a factor 3 below the best rate measured at batch 16 (3e-2, 0.17x), for
  margin: the rate that was best at 450 steps of batch 64 (3e-2) got worse at 1e-1.
* The scaled start of fu (``scale_fu_init``) is worth 0.21x against 0.68x on the other motor.

**Why the eigenvalues need their own rate and a short first epoch.** A model that has not yet
learned to carry the start temperature through a slow, barely rotating state settles on an estimate
from the inputs alone, about 1.2x persistence (8 K validation RMSE on the bench), and stays there:
at ``L = 128`` the states that could carry it either forget it (``|lambda| <= 0.5``: ``0.5^128``) or
turn through several radians over the window (a phase of 0.054 rad is 6.9 rad), so their gradient
is noise and Adam moves their log-parameters by far less than the ~2.4 (``theta``: 0.05 -> 0.005)
that would help. On short windows the start temperature is most of the answer, and a phase or a
magnitude that keeps it has a gradient of one sign. Measured on the bench (Table II's cells at the
sweeps' budget before this rule: 4 epochs, batch 16, peak lr 1e-2, scaled fu start; persistence
6.15 K):

========================================================  ======  ===================  ==========
variant                                                   models  beat persistence     test RMSE
========================================================  ======  ===================  ==========
as before (eigenvalue rate 1x, no short epoch)            8       2 of 8               3.6-7.3 K
eigenvalue rate 10x                                       8       6 of 8 (not r<=0.5)  1.1-7.3 K
eigenvalue rate 30x, the r_max = 0.5 cells                4       0 of 4               7.2-7.3 K
rate 10x + 1 short epoch in one shared schedule           12      6 of 12              1.2-7.2 K
rate 10x + 1 short epoch with its own schedule            12      12 of 12             0.70-2.18 K
5 epochs, rate 10x, 1 short epoch (pi row, two cells)     10      9 of 10              0.62-7.51 K
5 epochs, rate 10x, 2 short epochs (this rule), the same  10      10 of 10             0.70-1.23 K
========================================================  ======  ===================  ==========

The first five rows: seeds 0 and 1 of the cells [0, 0.5] at 0.1 pi and pi, [0, 1] at 0.5 pi and
[0.9, 1] at 0.1 pi, 0.5 pi and pi (the first two rows lack [0, 0.5] at pi and [0.9, 1] at 0.1 pi;
the third has the two [0, 0.5] cells). The last two: seeds 0-4 of [0, 0.5] and [0, 1] at pi, the
hardest cells. All of Table II at this rule (5 seeds, ``complexndm sweep table2``): 60 of 60 beat
persistence, 0.70-1.43 K a cell.

With one shared schedule the short epoch ends at the peak rate and the first whole-window steps
throw the eigenvalues inward (validation 16-38 K after the short epoch); a fresh warm-up lets them
adapt. The eigenvalues then leave their initial ring: in the 22 models of the last two rows and the
fifth, the largest ``|lambda|`` ended at 0.98-0.99 and the smallest phase at 0.002-0.011 rad,
whatever the ring (``sweeps`` says what this does to Table II).

**Why the exact start and the persistence weights.** Without them ``Re(C f0(y_past))`` misses the
measured ``y_0`` by 0.4-0.7 K on every target (``benchmarks/start_error.py``; ``docs/start-error.md``
has the diagnosis), and the linear baseline beat the model on the other motor's magnet (0.46 K
against 0.65 K). The README's example (``epochs=3,num_samples=20000``, ``benchmarks/learn_grid.py
--learn``; RMSE per target pm / yoke / tooth / winding):

=====  ==============  =============  =========================  ==============  =========
motor  exact_start     loss_weights   model (K)                  model / linear  overall
=====  ==============  =============  =========================  ==============  =========
bench  off             equal          0.57 / 0.72 / 0.65 / 1.43  0.94 (yoke)     0.91 K
bench  offset          persistence    0.26 / 0.54 / 0.57 / 1.30  0.71 (yoke)     0.77 K
bench  project         persistence    0.57 / 0.72 / 0.77 / 2.00  0.94 (yoke)     1.17 K
other  off             equal          0.65 / 0.51 / 0.64 / 1.46  1.42 (pm)       0.90 K
other  offset          persistence    0.34 / 0.33 / 0.42 / 1.24  0.76 (pm)       0.70 K
=====  ==============  =============  =========================  ==============  =========

The first-step RMSE with ``offset`` and the weights is at most 1.8x persistence's on the bench and
1.2x on the other motor (9.8x and 3.9x before). At the CLI's defaults (5 epochs) the pair gives
0.70 K on the bench and 0.56 K on the other motor, first step at most 1.7x persistence's.

**Why 14,400 steps of batch 2 and the softer weights.** The pair above left the README's example
at 0.77 K on the bench (0.6 K aimed at), and on seeds 1 and 2 its first step was 2.8x and 4.0x
persistence's. Every weighting at 1,803 steps traded the winding against the slow targets. More
steps of a smaller batch, at a lower rate, let the softer weights (``persistence_sqrt``) keep both:
8x the steps of an eighth of the batch cost about 2x the wall time on a CPU (the README's example
for a new user on the 2 cores, the bench simulated and the steps compiled: 42 s against 24 s; again,
from the caches: 35 s against 15 s; 2.0 ms a step against 5.1-5.7). README example, bench,
``benchmarks/learn_grid.py --learn``
(``docs/start-error.md`` has the ablation on both motors and at the CLI's defaults):

====  ==========================  ======  =======  ===================  ========================
seed  plan                        steps   overall  worst model/linear   worst 1st step / pers.
====  ==========================  ======  =======  ===================  ========================
0     batch 16, persistence       1,803   0.773 K  0.71                 1.8x
0     batch 4, persistence_sqrt   7,218   0.586 K  0.57                 2.0x
0     batch 2, persistence        14,439  0.573 K  0.50                 1.5x
0     batch 2, persistence_sqrt   14,439  0.531 K  0.52                 1.6x
1     batch 16, persistence       1,803   0.905 K  0.79                 2.8x
1     batch 4, persistence_sqrt   7,218   0.770 K  0.76                 1.7x
1     batch 2, persistence_sqrt   14,439  0.571 K  0.52                 1.1x
2     batch 16, persistence       1,803   0.748 K  0.91                 4.0x
2     batch 4, persistence_sqrt   7,218   0.502 K  0.41                 2.05x
2     batch 2, persistence_sqrt   14,439  0.447 K  0.42                 1.6x
====  ==========================  ======  =======  ===================  ========================

The sweeps keep the batch-16 steps with these weights (``sweeps.SWEEP_RULE``): a sweep's many
models a step pay for every step.

Why: a run learns from its *steps*, not its epochs. On the 20 h bench (~9,600 training windows at
L = 128) batch 1024 makes 9 steps an epoch and a short run learns nothing, while 1,800 steps of
batch 16 cost about as much on a CPU as 450 of batch 64 and do learn. The
eigenvalues need their own rate and short first epochs because a model that has not learned to
carry the start temperature through a slow, barely rotating state settles at about 1.2x
persistence: over a whole window the gradient of the states that could carry it is noise, while on
short windows it has one sign. ``docs/recipe.md`` holds the measurements behind each number, with
the commands that reproduce them.
The exact start and the per-target weights (``exact_start`` offset, ``loss_weights``
persistence_sqrt) because ``Re(C f0(y_past))`` misses the measured ``y_0`` by 0.4-0.7 K on every
target; with them and 14,400 steps of batch 2, the model beats the linear baseline by at least 20 %
on every target at the README's example and the CLI's defaults on both motors, its first step
within 2x persistence's. ``docs/start-error.md`` holds the diagnosis and the ablation, with the
commands.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from complexndm_core.model.config import Config
from complexndm_core.training.loop import Callback
from complexndm_core.training.step import epoch_plan

RECIPES = ("learn", "paper")
LEARN_EPOCHS = 5          # epochs of a learn-recipe run when the user sets none
MIN_STEPS = 1_800         # steps a run needs to learn on the bench (docs/recipe.md): fewer is warned of
TARGET_STEPS = 14_400     # steps the batch rule aims for (8x MIN_STEPS: docs/start-error.md)
MIN_BATCH, MAX_BATCH = 2, 1024
LR_BATCH, LR_16 = 16, 1e-2   # peak learning rate at batch 16 (a factor 3 below the best measured, docs/recipe.md)
MAX_LR = 3e-2             # above it the loss jumps (1e-1 at batch 64: 1.33x persistence)
EIGEN_LR_SCALE = 10.0     # the eigenvalues' learning-rate factor (docs/recipe.md)
SHORT_LENGTH = 8          # estimation length of the short epochs' windows
MAX_SHORT_EPOCHS = 2      # short epochs of a long run (at most half of its epochs)
LEARN_START = "offset"    # the learn recipe's exact start (see the module docstring)
LEARN_WEIGHTS = "persistence_sqrt"   # the learn recipe's per-target loss weights
RECIPE_FIELDS = ("epochs", "batch_size", "peak_lr", "scale_fu_init", "eigen_lr_scale", "short_epochs")
# what the learn recipe may choose of the optimisation
WEIGHT_WORDS = {"equal": "every target alike", "persistence": "each target's loss over persistence's MSE",
                "persistence_sqrt": "each target's loss over persistence's RMSE"}
START_FIELDS = ("exact_start", "loss_weights")   # and of the start and the loss (not in the paper either)


@dataclass(frozen=True)
class Rule:
    """What the learn recipe aims for: the steps its batch rule wants, the smallest batch it takes,
    and the loss weights. The default is the recipe's own; the sweeps take fewer steps of a larger
    batch (``sweeps.SWEEP_RULE``)."""
    target_steps: int = TARGET_STEPS
    min_batch: int = MIN_BATCH
    loss_weights: str = LEARN_WEIGHTS


def learn_batch(n_windows: int, epochs: int, rule: Rule = Rule()) -> int:
    """The largest power of two in ``[rule.min_batch, MAX_BATCH]`` with ``n_windows * epochs / batch >=
    rule.target_steps`` (``rule.min_batch`` when none has), never more than ``n_windows``."""
    want = n_windows * epochs / rule.target_steps
    batch = rule.min_batch
    while batch * 2 <= min(want, MAX_BATCH):
        batch *= 2
    return max(1, min(batch, n_windows))


def learn_lr(batch: int) -> float:
    """``LR_16 * sqrt(batch / 16)``, at most ``MAX_LR``."""
    return min(MAX_LR, LR_16 * math.sqrt(batch / LR_BATCH))


def learn_short_epochs(epochs: int) -> int:
    """``min(MAX_SHORT_EPOCHS, epochs // 2)``: 0 for one epoch, 1 for 2-3, 2 from 4 on."""
    return min(MAX_SHORT_EPOCHS, epochs // 2)


@dataclass(frozen=True)
class Plan:
    config: Config            # the configuration the run trains with
    recipe: str               # "learn" or "paper"
    chosen: dict              # field -> the rule that chose it (fields the user set are absent)
    n_windows: int            # training windows
    batch: int                # windows per step
    steps_per_epoch: int
    total_steps: int
    warning: str | None = None  # why this plan may not learn, or None

    def whole_window_start(self) -> int:
        """Steps before the first step over whole windows (those of the short epochs)."""
        return self.config.short_epochs * self.steps_per_epoch

    def describe(self, step_ms: float | None = None, rule: str | None = None) -> str:
        """One line: steps, epochs, batch, learning rate, which rule chose them (``rule`` replaces
        the recipe's own words), and the expected duration from ``step_ms`` (ms a step) when given."""
        c = self.config
        text = (f"plan: {self.total_steps:,} steps = {c.epochs} epochs x {self.steps_per_epoch:,} steps of batch "
                f"{self.batch} over {self.n_windows:,} training windows, peak lr {c.peak_lr:.3g}")
        if c.short_epochs:
            text += f" (the first {c.short_epochs} epoch(s) on each window's first {c.short_length} steps)"
        if c.eigen_lr_scale != 1.0:
            text += f", eigenvalues at {c.eigen_lr_scale:g}x"
        if c.exact_start != "off":
            text += f", exact start {c.exact_start}"
        if c.loss_weights != "equal":
            text += f", {c.loss_weights} loss weights"
        if rule is None and self.recipe == "learn":
            rule = "the learn recipe chose " + ("; ".join(f"{k} {v}" for k, v in self.chosen.items())
                                                if self.chosen else "nothing: every value as given")
        text += f"; {rule or 'the paper recipe: every value as given (Table IV unless set)'}"
        if step_ms is not None:
            text += f"; expected {duration(self.total_steps * step_ms / 1000.0)} at {step_ms:.1f} ms a step"
        if self.warning:
            text += f"; warning: {self.warning}"
        return text


def duration(seconds: float) -> str:
    """``75 -> '1 min 15 s'``, ``42 -> '42 s'``."""
    s = int(round(seconds))
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


def plan(config: Config, n_windows: int, recipe: str = "learn", user_set=(), rule: Rule = Rule()) -> Plan:
    """The run's plan under ``recipe`` for ``n_windows`` training windows. ``user_set``: the fields
    the user gave (kept as they are); ``paper`` keeps ``config`` as it is; ``rule``: what the learn
    recipe aims for."""
    if recipe not in RECIPES:
        raise ValueError(f"recipe must be one of {', '.join(RECIPES)} (got {recipe!r})")
    if not (isinstance(n_windows, int) and n_windows > 0):
        raise ValueError(f"a plan needs at least one training window (got {n_windows!r})")
    chosen, changes = {}, {}
    if recipe == "learn":
        user_set = set(user_set)
        epochs = config.epochs if "epochs" in user_set else LEARN_EPOCHS
        if "epochs" not in user_set:
            changes["epochs"] = epochs
            chosen["epochs"] = f"{epochs} (the learn recipe's default)"
        batch = config.batch_size
        if "batch_size" not in user_set:
            batch = changes["batch_size"] = learn_batch(n_windows, epochs, rule)
            chosen["batch_size"] = (f"{batch} (largest power of two in [{rule.min_batch}, {MAX_BATCH}] with "
                                    f">= {rule.target_steps:,} steps)")
        if "peak_lr" not in user_set:
            lr = changes["peak_lr"] = learn_lr(min(batch, n_windows))
            chosen["peak_lr"] = f"{lr:.3g} ({LR_16:g} x sqrt(batch / {LR_BATCH}), at most {MAX_LR:g})"
        if "scale_fu_init" not in user_set:
            changes["scale_fu_init"] = True
            chosen["scale_fu_init"] = "on (LRU-style scaled start)"
        if "eigen_lr_scale" not in user_set:
            changes["eigen_lr_scale"] = EIGEN_LR_SCALE
            chosen["eigen_lr_scale"] = f"{EIGEN_LR_SCALE:g} (the eigenvalues learn {EIGEN_LR_SCALE:g}x faster)"
        short_length = config.short_length if "short_length" in user_set else SHORT_LENGTH
        short = learn_short_epochs(epochs)
        if "short_epochs" not in user_set and short and config.estimation_length >= 2 * short_length:
            changes["short_epochs"], changes["short_length"] = short, short_length
            chosen["short_epochs"] = (f"{short} (min({MAX_SHORT_EPOCHS}, epochs // 2) epochs first on each "
                                      f"window's first {short_length} steps)")
        if "exact_start" not in user_set:
            changes["exact_start"] = LEARN_START
            chosen["exact_start"] = f"{LEARN_START} (the estimate starts at the measured y_0)"
        if "loss_weights" not in user_set:
            changes["loss_weights"] = rule.loss_weights
            chosen["loss_weights"] = f"{rule.loss_weights} ({WEIGHT_WORDS[rule.loss_weights]})"
    config = config.replace(**changes)
    batch, per_epoch, total = epoch_plan(n_windows, config.batch_size, config.epochs)
    warning = None
    if total < MIN_STEPS:
        warning = (f"{total:,} steps are fewer than the {MIN_STEPS:,} a run needed to learn on the bench; "
                   f"a smaller batch or more epochs gives more")
    return Plan(config=config, recipe=recipe, chosen=chosen, n_windows=n_windows, batch=batch,
                steps_per_epoch=per_epoch, total_steps=total, warning=warning)


class StepTimer(Callback):
    """Times the ``timed`` steps after step ``after + 1`` (that one may still warm up) and calls
    ``report(step_ms)`` once with their mean, in milliseconds. ``after``: steps not to time, such as
    a plan's short epochs (:meth:`Plan.whole_window_start`), which are cheaper than the rest."""

    def __init__(self, report, timed: int = 3, after: int = 0):
        self.report, self.timed, self.after, self.t_first, self.done = report, timed, after, None, False

    def on_step(self, record: dict) -> None:
        import time

        if self.done:
            return
        if record["step"] == self.after + 1:
            self.t_first = time.perf_counter()
        elif self.t_first is not None and record["step"] == self.after + 1 + self.timed:
            self.done = True
            self.report(1000.0 * (time.perf_counter() - self.t_first) / self.timed)
