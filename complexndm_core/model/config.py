"""The one typed, validated configuration object of a complexNDM run.

Every default is the paper's (Table IV and section IV-C), so ``Config()`` is the
paper's model and training setup. Fields that are not in the paper (``scale_fu_init``,
``exact_start``, ``f0_linear``, ``loss_weights``, ``eigen_lr_scale``, the short epochs) are off by default.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import re
from dataclasses import dataclass
from pathlib import Path

from complexndm_core.model.eigen import valid_max_phase
from complexndm_core.model.recurrence import MODES

FLOAT32_MAX = 3.4028234663852886e38   # the largest finite float32: parameters and learning rates are float32
SEED_LIMIT = 2 ** 32                  # seeds are unsigned 32-bit (jax.random.key and NumPy both take them)
START_MODES = ("off", "project", "offset")    # how the model's estimate starts from y_0 (model.exact_start)
LOSS_WEIGHTS = ("equal", "persistence", "persistence_sqrt")   # how the targets weigh in the loss (baselines.loss_weights)
NOT_TRAINING = ("edits",)             # fields set on a trained run (model surgery), not training settings: no flag, no form field


@dataclass(frozen=True)
class Config:
    # --- structure (Table IV) ---
    n_state: int = 32                 # complex hidden states (even): n_state/2 unique eigenvalues + conjugates
    prediction_length: int = 8        # past target samples fed to f0
    estimation_length: int = 128      # recurrent steps per training window
    hidden_size: int = 32             # neurons per hidden layer of f0 and fu
    hidden_layers: int = 2            # hidden layers of f0 and fu
    n_inputs: int = 10                # control inputs per step
    n_targets: int = 4                # temperatures estimated
    # --- eigenvalue prior (section III-B/C, Table IV) ---
    r_min: float = 0.9                # inner radius of the initial eigenvalue ring
    r_max: float = 1.0                # outer radius of the initial eigenvalue ring
    max_phase: float = 0.1 * math.pi  # phase upper bound Phi, radians
    scale_fu_init: bool = False       # scale fu's output-layer init by sqrt(1-|lambda|^2) per state (faster start; forward unchanged)
    exact_start: str = "off"          # start: off (eq. 8) | project (x_0 moved so Re(C x_0) = y_0) | offset (y_t = y_0 + Re(C (x_t - x_0)))
    steady_fu: bool = False           # fu feeds each mode (1 - lambda) fu(u): fu(u) is its steady state, lambda its speed (not in the paper)
    f0_linear: bool = False           # f0 gains a linear path: x_0 = f0(y_past) + y_past W, W complex, starting at 0 (not in the paper)
    # --- loss (section III-D) ---
    smooth_q: float = 0.1             # Q, weight of the smoothness term; 0 switches it off
    loss_weights: str = "equal"       # per-target loss weights: equal (the paper) | persistence (1 / persistence MSE on the training windows) | persistence_sqrt (1 / its RMSE)
    # --- optimisation (section IV-C, Table IV) ---
    batch_size: int = 1024            # training windows per step
    epochs: int = 300                 # passes over the training windows
    init_lr: float = 1e-7             # learning rate at step 0
    peak_lr: float = 2e-4             # learning rate at the end of warm-up
    end_lr: float = 1e-7              # learning rate at the end of the cosine decay
    warmup_frac: float = 0.1          # fraction of all steps spent in linear warm-up
    weight_decay: float = 1e-4        # AdamW decoupled weight decay (optax's default)
    eigen_lr_scale: float = 1.0       # learning-rate factor of v_log/theta_log; != 1 gives them their own group, without weight decay
    short_epochs: int = 0             # first epochs trained on each window's first short_length steps (0 = off, the paper)
    short_length: int = 8             # estimation length of the short epochs, steps (at most estimation_length)
    # --- data ---
    num_samples: int = 200_000        # random subset of training windows (0 = all)
    downsample: int = 8               # mean-downsampling factor (2 Hz -> 0.25 Hz)
    sample_period_s: float = 0.5      # raw sample period of the data, seconds
    val_profiles: tuple[int, ...] = (58,)     # profile ids held out for validation
    test_profiles: tuple[int, ...] = (65, 72) # profile ids held out for testing
    # --- run ---
    seed: int = 0                     # PRNG seed of initialisation, window subset and batch order
    mode: str = "auto"                # recurrence: auto | parallel | serial | fused
    snapshot_every: int = 50          # train steps between eigenvalue snapshots
    edits: tuple[str, ...] = ()       # model-surgery edits applied to a trained run's parameters, in order (surgery.py; not a training setting)

    def __post_init__(self):
        _check(self.n_state > 0 and self.n_state % 2 == 0, "n_state", "must be even and positive", self.n_state)
        for name in ("prediction_length", "estimation_length", "hidden_size", "hidden_layers",
                     "n_inputs", "n_targets", "batch_size", "epochs", "downsample", "snapshot_every"):
            v = getattr(self, name)
            _check(isinstance(v, int) and not isinstance(v, bool) and v > 0, name, "must be a positive integer", v)
        _check(0.0 <= self.r_min < self.r_max <= 1.0, "r_min/r_max", "must satisfy 0 <= r_min < r_max <= 1",
               (self.r_min, self.r_max))
        _check(valid_max_phase(self.max_phase), "max_phase",
               "must be in (0, 2π] rad (the phase is stored as a log)", self.max_phase)
        _check(math.isfinite(self.smooth_q) and self.smooth_q >= 0, "smooth_q", "must be >= 0", self.smooth_q)
        for name in ("init_lr", "peak_lr", "end_lr"):
            v = getattr(self, name)
            _check(math.isfinite(v) and 0 <= v <= FLOAT32_MAX, name,
                   f"must be a learning rate >= 0 that is finite in float32 (<= {FLOAT32_MAX:.4g})", v)
        _check(self.peak_lr > 0, "peak_lr", "must be > 0", self.peak_lr)
        _check(0.0 <= self.warmup_frac < 1.0, "warmup_frac", "must be in [0, 1)", self.warmup_frac)
        _check(math.isfinite(self.weight_decay) and self.weight_decay >= 0, "weight_decay", "must be >= 0",
               self.weight_decay)
        _check(math.isfinite(self.eigen_lr_scale) and self.eigen_lr_scale > 0, "eigen_lr_scale", "must be > 0",
               self.eigen_lr_scale)
        _check(isinstance(self.short_epochs, int) and not isinstance(self.short_epochs, bool)
               and 0 <= self.short_epochs < self.epochs, "short_epochs",
               f"must be an integer in [0, epochs - 1] = [0, {self.epochs - 1}]", self.short_epochs)
        _check(isinstance(self.short_length, int) and not isinstance(self.short_length, bool) and self.short_length > 0
               and (self.short_epochs == 0 or self.short_length <= self.estimation_length), "short_length",
               f"must be a positive integer, at most estimation_length ({self.estimation_length}) when "
               f"short_epochs > 0", self.short_length)
        _check(isinstance(self.num_samples, int) and self.num_samples >= 0, "num_samples", "must be >= 0",
               self.num_samples)
        for name in ("scale_fu_init", "f0_linear", "steady_fu"):
            _check(isinstance(getattr(self, name), bool), name, "must be true or false", getattr(self, name))
        _check(math.isfinite(self.sample_period_s) and self.sample_period_s > 0, "sample_period_s",
               "must be a finite number > 0", self.sample_period_s)
        _check(isinstance(self.seed, int) and not isinstance(self.seed, bool) and 0 <= self.seed < SEED_LIMIT,
               "seed", f"must be an integer in [0, {SEED_LIMIT - 1}]", self.seed)
        _check(self.mode in MODES, "mode", f"must be one of {', '.join(MODES)}", self.mode)
        _check(self.exact_start in START_MODES, "exact_start", f"must be one of {', '.join(START_MODES)}",
               self.exact_start)
        _check(self.loss_weights in LOSS_WEIGHTS, "loss_weights", f"must be one of {', '.join(LOSS_WEIGHTS)}",
               self.loss_weights)
        overlap = set(self.val_profiles) & set(self.test_profiles)
        _check(not overlap, "val_profiles/test_profiles", "must not share profiles", sorted(overlap))
        _check(isinstance(self.edits, (tuple, list)) and all(isinstance(e, str) for e in self.edits), "edits",
               "must be a list of edit texts such as 'remove 3'", self.edits)
        object.__setattr__(self, "edits", tuple(self.edits))
        object.__setattr__(self, "val_profiles", tuple(int(p) for p in self.val_profiles))
        object.__setattr__(self, "test_profiles", tuple(int(p) for p in self.test_profiles))

    @property
    def n_unique(self) -> int:
        """Number of unique eigenvalues (the other half are their conjugates)."""
        return self.n_state // 2

    @property
    def dt_s(self) -> float:
        """Model step in seconds: raw sample period times the downsampling factor (4 s by default)."""
        return self.sample_period_s * self.downsample

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["val_profiles"] = list(self.val_profiles)
        d["test_profiles"] = list(self.test_profiles)
        d["edits"] = list(self.edits)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config field(s): {', '.join(unknown)}")
        kw = dict(d)
        for k in ("val_profiles", "test_profiles", "edits"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)


def _check(ok: bool, name: str, rule: str, value) -> None:
    if not ok:
        raise ValueError(f"{name} {rule} (got {value!r})")


@functools.cache
def field_help() -> dict[str, str]:
    """One-line description of every config field, from the comments of :class:`Config` (for --help
    and the app). Read once per process from this module's text with a regular expression: no
    ``inspect`` or ``ast``, whose parser is not safe to run beside another thread that compiles."""
    text = Path(__file__).read_text(encoding="utf-8")
    body = text[text.index("class Config:"):text.index("    def __post_init__")]
    return {m.group(1): m.group(2).strip()
            for m in re.finditer(r"^\s+(\w+): [^=]+= [^#\n]+#\s*(.+)$", body, re.M)}
