"""Named starting points of training, the one home of every preset: the Train page's presets, the
sweeps' budgets (the CLI's ``sweep`` and ``grid``, the Train a grid page) and the rule they share.

A :class:`Preset` is a recipe and the ``Config`` fields it sets, as if the user had set them: the
``learn`` recipe plans every other optimisation field for the data's training windows
(:func:`recipe.plan`, with the preset's :class:`recipe.Rule`); the ``paper`` recipe keeps
``Config()``'s values (the paper's Table IV). A train preset also names the bench it trains on.
Pages and the command line describe a preset with :meth:`Preset.describe`, so no prose restates it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from complexndm_core.data.bench import DEFAULT_BENCH_HOURS
from complexndm_core.model.config import Config
from complexndm_core.training import recipe

# The sweeps' rule: the learn recipe's loss weights at MIN_STEPS steps from batch 16 rather than its
# TARGET_STEPS from batch 2, since a sweep's many models a step pay for every step.
SWEEP_RULE = recipe.Rule(target_steps=recipe.MIN_STEPS, min_batch=16, loss_weights=recipe.LEARN_WEIGHTS)


@dataclass(frozen=True)
class Preset:
    """A recipe and the fields it sets on ``Config()``; the bench of a train preset."""
    label: str                                   # what the app shows
    recipe: str                                  # "learn" plans what ``fields`` leaves; "paper" keeps Config()'s
    fields: dict = field(default_factory=dict)   # the Config fields it sets (kept as a user's)
    about: str = ""                              # what it is for, one phrase
    rule: recipe.Rule = recipe.Rule()            # what the learn recipe aims for
    bench_seed: int = 0                          # the bench a train preset trains on
    bench_hours: float = DEFAULT_BENCH_HOURS

    def plan(self, n_windows: int, **changes) -> recipe.Plan:
        """The plan of this preset for ``n_windows`` training windows; ``changes`` (other fields,
        such as a regime's) count as set by the user too."""
        config = Config().replace(**{**self.fields, **changes})
        return recipe.plan(config, n_windows, self.recipe, user_set={*self.fields, *changes}, rule=self.rule)

    def describe(self, n_windows: int | None = None, **changes) -> str:
        """What the preset trains, in words: its purpose, its recipe and the fields it sets, and given
        ``n_windows`` its plan's line (:meth:`recipe.Plan.describe`) instead of the fields."""
        if self.recipe == "learn":
            rule = (f"the learn recipe ({self.rule.target_steps:,} steps from batch {self.rule.min_batch}, "
                    f"{self.rule.loss_weights} loss weights)")
        else:
            rule = "Config()'s values (the paper's Table IV)"
        fields = ", ".join(f"{k} = {v}" for k, v in self.fields.items())
        text = self.plan(n_windows, **changes).describe(rule=rule) if n_windows else \
            rule + (f" with {fields}" if fields else "")
        return f"{self.about}: {text}" if self.about else text


LEARN, TABLE_IV, QUICK, TINY = "learn", "table-iv", "quick", "tiny"
_QUICK = {"epochs": 3, "num_samples": 10_000, "estimation_length": 64}
TRAIN_PRESETS: dict[str, Preset] = {
    LEARN: Preset(f"Learn (the learn recipe, {recipe.LEARN_EPOCHS} epochs)", "learn", about="the CLI's default run"),
    TABLE_IV: Preset("Table IV (the paper's setup)", "paper",
                     about="the paper's exact setup, sized for 185 h of data and a GPU"),
    QUICK: Preset(f"Quick (CPU-sized, {_QUICK['epochs']} epochs at L = {_QUICK['estimation_length']})", "learn", _QUICK,
                  about="a CPU-sized run"),
    # serial: lax.scan compiles fastest at this size, and compiling is most of a tiny run
    TINY: Preset("Tiny (test, seconds)", "paper",
                 {"epochs": 1, "batch_size": 64, "num_samples": 256, "estimation_length": 16, "n_state": 8,
                  "hidden_size": 8, "snapshot_every": 2, "mode": "serial"},
                 about="a check that everything runs, in seconds", bench_hours=12.0),
}
DEFAULT_TRAIN_PRESET = LEARN

DEFAULT_BUDGET = "default"
BUDGETS: dict[str, Preset] = {
    "default": Preset("default", "learn", {"num_samples": 0}, about="the sweeps' plan for every training window",
                      rule=SWEEP_RULE),
    "paper": Preset("paper", "paper", about="the paper's budget, for a GPU"),
    # serial: compiles fastest at this size
    "tiny": Preset("tiny", "paper", {"epochs": 1, "batch_size": 16, "num_samples": 48, "estimation_length": 16,
                                     "hidden_size": 8, "n_state": 8, "peak_lr": 3e-3, "mode": "serial"},
                   about="a check that everything runs, in seconds"),
}


def budget(name: str) -> Preset:
    """The sweep budget ``name``; ``ValueError`` naming the choices otherwise."""
    if name not in BUDGETS:
        raise ValueError(f"budget must be one of {', '.join(BUDGETS)} (got {name!r})")
    return BUDGETS[name]
