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
  a fresh AdamW state and their own warm-up and decay (``train``);
* ``exact_start``: :data:`LEARN_START` (``offset``): the estimate is ``y_0 + Re(C (x_t - x_0))``,
  so every window starts at its measured temperature (``model.exact_start``);
* ``loss_weights``: :data:`LEARN_WEIGHTS` (``persistence_sqrt``): each target's loss over
  persistence's RMSE on the training windows (``baselines.loss_weights``).

Everything the user set is kept as given (a run with both epochs and batch set can still be
short: :func:`plan` warns below :data:`MIN_STEPS`, 1,800, the fewest that learn on the bench).

Why each choice:

* A run learns from its *steps*, not its epochs. On the 20 h bench (~9,600 training windows at
  L = 128) batch 1024 makes 9 steps an epoch and learns nothing at any rate; a small batch costs
  about as much a step on a CPU, so it buys steps almost for free.
* ``LR_16`` sits a factor 3 below the best rate at batch 16, for margin; above :data:`MAX_LR` the
  loss jumps.
* The eigenvalues get their own rate and the short first epochs because a model that has not yet
  learned to carry the start temperature through a slow, barely rotating state settles on an
  estimate from the inputs alone (about 1.2x persistence) and stays there: over a whole window the
  states that could carry it forget it (``|lambda| <= 0.5``: ``0.5^128``) or turn through radians,
  so their gradient is noise, while on short windows it has one sign. The short epochs have a
  schedule of their own: ending them at the peak rate throws the eigenvalues inward.
* The exact start and the per-target weights because ``Re(C f0(y_past))`` alone misses the measured
  ``y_0`` on every target (the precision of ``f0``, not a bias), which costs the first steps of
  every window and lets the linear baseline win on the slow targets.
* 14,400 steps of batch 2 with the softer ``persistence_sqrt`` weights because fewer steps of a
  larger batch trade the winding against the slow targets under every weighting; more, smaller
  steps at a lower rate get both.

``docs/recipe.md`` holds the measurements behind each number and ``docs/start-error.md`` the
diagnosis of the start error and the ablation of the start fields, each with the command that
reproduces it. The sweeps keep fewer steps of a larger batch (``sweeps.SWEEP_RULE``): a sweep's
many models a step pay for every step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from complexndm_core.model.config import Config
from complexndm_core.training.step import epoch_plan

RECIPES = ("learn", "paper")
LEARN_EPOCHS = 5          # epochs of a learn-recipe run when the user sets none
MIN_STEPS = 1_800         # the fewest steps that learn on the bench (docs/recipe.md): fewer is warned of
TARGET_STEPS = 14_400     # steps the batch rule aims for (docs/start-error.md)
MIN_BATCH, MAX_BATCH = 2, 1024
LR_BATCH, LR_16 = 16, 1e-2   # peak learning rate at batch 16, a factor 3 below the best there (docs/recipe.md)
MAX_LR = 3e-2             # the largest peak rate; above it the loss jumps (docs/recipe.md)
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
