"""A trained run as a motor's controller runs it: one raw sample at a time, in physical units.

The model of eq. 8 split into the two programs a controller calls (:func:`observer_programs`):

    start(y_past)            P measured temperatures (P, 4) °C            -> state (S,)
    update(state, features)  one model step's inputs (10,) in V, A, rpm, Nm, °C -> (state (S,), temperatures (4,) °C)

with ``state = [Re x (K), Im x (K), offset (4)]``, ``S = 2K + 4``: the ``K`` hidden states whose row of
``C`` is not zero (a state with a zero row never reaches an output, the recurrence being diagonal, so a
model with removed modes has a smaller state) and ``exact_start="offset"``'s read-out offset
(zero for the other starts). The normalisation constants (the run's scales) are inside both programs.

A model step's ``features`` are the means, over ``downsample`` consecutive raw samples (8 at 2 Hz: one
step of 4 s), of the inputs in ``INPUT_COLS`` order, ``i_s = sqrt(i_d^2 + i_q^2)`` and
``u_s = sqrt(u_d^2 + u_q^2)`` taken of each raw sample before the mean: what ``data.frames`` does to a
profile (:func:`frames.input_features`, :func:`frames.downsample_mean`). :class:`Observer` does it
sample by sample and calls the programs; the same programs are what ``deploy.export`` writes out, so an
exported file and this observer compute the same thing.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.data.frames import INPUT_COLS, MEASURED_COLS, TARGET_COLS, input_features, validate_scales
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.model.network import exact_start, mlp_pairs, readout_pairs, start_gain, steady_terms
from complexndm_core.model.recurrence import step_pairs


class ObserverError(ValueError):
    """Input the observer cannot take; the message is one sentence naming the cause."""


@dataclass(frozen=True)
class ObserverSpec:
    """What a caller of the two programs needs to know (``model.json`` holds it)."""
    prediction_length: int     # P: measured model steps the start takes
    estimation_length: int     # L: model steps the run was trained to estimate from one start
    downsample: int            # raw samples per model step
    sample_period_s: float     # seconds between raw samples
    state_size: int            # S = 2K + n_targets
    n_kept: int                # K: hidden states kept (those whose row of C is not zero)
    n_states: int              # the run's hidden states (n_state)
    exact_start: str           # the run's start rule (Config.exact_start)

    @property
    def step_s(self) -> float:
        """Seconds of one model step."""
        return self.sample_period_s * self.downsample

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> "ObserverSpec":
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in d]
        if missing:
            raise ObserverError(f"The observer description lacks {', '.join(missing)}.")
        return cls(**{n: d[n] for n in names})


@dataclass(frozen=True)
class ObserverModel:
    """The constants of the two programs, float32 numpy: a run's parameters cut to the kept states."""
    spec: ObserverSpec
    params: dict               # f0, fu (output columns of the kept states) and C (their rows), as network.py has them
    lam_re: np.ndarray         # (K,) real parts of the kept states' eigenvalues
    lam_im: np.ndarray         # (K,) imaginary parts
    gain: np.ndarray | None    # (4, 4) G^-1 of the projected start (network.start_gain), else None
    input_scales: np.ndarray   # (10,) divisors of the inputs, INPUT_COLS order
    target_scales: np.ndarray  # (4,) divisors of the temperatures, TARGET_COLS order
    kept: np.ndarray           # (K,) int the run's state index of each kept state


def observer_model(params: dict, config: Config, scales: Mapping[str, float]) -> ObserverModel:
    """The :class:`ObserverModel` of a run's parameters (edited or not), config and scales."""
    scales = validate_scales(scales)
    c = np.asarray(params["C"]["w_re"]), np.asarray(params["C"]["w_im"])
    kept = np.flatnonzero((c[0] != 0).any(axis=1) | (c[1] != 0).any(axis=1))
    lam = np.asarray(eigenvalues(jnp.asarray(params["v_log"]), jnp.asarray(params["theta_log"])))[kept]

    def out_cols(enc):
        o = enc["out"]
        cols = {**enc, "out": {"w_re": np.asarray(o["w_re"])[:, kept], "w_im": np.asarray(o["w_im"])[:, kept],
                               "b_re": np.asarray(o["b_re"])[kept], "b_im": np.asarray(o["b_im"])[kept]}}
        if "lin" in enc:                          # Config.f0_linear: the path's columns are the states'
            cols["lin"] = {k: np.asarray(v)[:, kept] for k, v in enc["lin"].items()}
        return cols

    cut = {"f0": out_cols(params["f0"]), "fu": out_cols(params["fu"]),
           "C": {"w_re": c[0][kept], "w_im": c[1][kept]}}
    cut = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32), cut)
    gain = np.asarray(start_gain(cut), np.float32) if config.exact_start == "project" else None
    spec = ObserverSpec(prediction_length=config.prediction_length, estimation_length=config.estimation_length,
                        downsample=config.downsample, sample_period_s=config.sample_period_s,
                        state_size=2 * len(kept) + config.n_targets, n_kept=len(kept), n_states=config.n_state,
                        exact_start=config.exact_start)
    return ObserverModel(spec=spec, params=cut, lam_re=np.real(lam).astype(np.float32),
                         lam_im=np.imag(lam).astype(np.float32), gain=gain,
                         input_scales=np.asarray([scales[c] for c in INPUT_COLS], np.float32),
                         target_scales=np.asarray([scales[c] for c in TARGET_COLS], np.float32), kept=kept)


def observer_programs(model: ObserverModel) -> tuple[Callable, Callable]:
    """``(start, update)``: the observer's two programs as pure JAX functions with the model's constants
    closed over (what is jitted here and exported by ``deploy.export``).

    ``start(y_past (P, 4) °C) -> state (S,)``: eq. 8's ``x_0 = f0(y_past)`` with the run's start rule.
    ``update(state (S,), features (10,)) -> (state (S,), temperatures (4,) °C)``: one step of eq. 8,
    ``x_t = lambda x_{t-1} + fu(u_t)``, ``y_t = Re(C x_t)`` (+ the start's offset).
    """
    p = jax.tree_util.tree_map(jnp.asarray, model.params)
    lr, li = jnp.asarray(model.lam_re), jnp.asarray(model.lam_im)
    gain = None if model.gain is None else jnp.asarray(model.gain)
    u_scale, y_scale = jnp.asarray(model.input_scales), jnp.asarray(model.target_scales)
    k, n_y, rule = model.spec.n_kept, len(TARGET_COLS), model.spec.exact_start

    def start(y_past):
        y = (y_past / y_scale[None, :]).reshape((1, -1))                       # (1, P*4) time-major
        x0r, x0i = mlp_pairs(p["f0"], y)
        x0r, x0i, offset = exact_start(p, y, x0r, x0i, rule, gain)
        offset = jnp.zeros((1, n_y), jnp.float32) if offset is None else offset
        return jnp.concatenate([x0r[0], x0i[0], offset[0]])

    def update(state, features):
        ur, ui = mlp_pairs(p["fu"], (features / u_scale).reshape((1, -1)))
        if "steady" in p["fu"]:                   # Config.steady_fu: (1 - lambda) fu(u_t)
            ur, ui = steady_terms(lr, li, ur, ui)
        xr, xi = step_pairs(lr, li, state[:k], state[k:2 * k], ur[0], ui[0])
        offset = state[2 * k:]
        y = readout_pairs(p, xr, xi) + offset
        return jnp.concatenate([xr, xi, offset]), y * y_scale

    return start, update


def program_shapes(spec: ObserverSpec) -> tuple[tuple, tuple]:
    """The float32 argument shapes of ``(start, update)``: ``((P, 4),)`` and ``((S,), (10,))``."""
    return ((spec.prediction_length, len(TARGET_COLS)),), ((spec.state_size,), (len(INPUT_COLS),))


@dataclass(frozen=True)
class ObserverState:
    """Everything an :class:`Observer` carries between samples: save it, and resume from it."""
    x: np.ndarray | None       # (S,) float32 the programs' state; None before the first start
    block: np.ndarray          # (10,) float64 sum of the current model step's input features so far
    count: int                 # raw samples in that sum (0 to downsample - 1)
    steps: int                 # model steps estimated since the last start

    def to_dict(self) -> dict:
        """Plain JSON (float32 and float64 values written exactly as decimal text)."""
        return {"x": None if self.x is None else [float(v) for v in self.x], "block": [float(v) for v in self.block],
                "count": int(self.count), "steps": int(self.steps)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "ObserverState":
        try:
            x = None if d["x"] is None else np.asarray(d["x"], np.float32)
            return cls(x=x, block=np.asarray(d["block"], np.float64).reshape(len(INPUT_COLS)),
                       count=int(d["count"]), steps=int(d["steps"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ObserverError(f"The saved observer state is malformed ({e}).") from None


def empty_state() -> ObserverState:
    """The state before any sample and any start."""
    return ObserverState(x=None, block=np.zeros(len(INPUT_COLS)), count=0, steps=0)


class Observer:
    """A streaming temperature observer: :meth:`start` it from measured temperatures, then give it one
    raw sample at a time (:meth:`update`); every ``downsample``-th sample it returns the four
    temperatures, °C. ``start`` and ``update`` are the two programs (numpy in, numpy out): the jitted
    JAX ones (:meth:`from_model`) or an exported file's (``deploy.export.load_export``)."""

    def __init__(self, spec: ObserverSpec, start: Callable, update: Callable, state: ObserverState | None = None):
        self.spec = spec
        self.start_program, self.update_program = start, update  # numpy in, numpy out
        self.state = state or empty_state()

    @property
    def state(self) -> ObserverState:
        """A copy of the observer's state (:meth:`resumed` goes on from it)."""
        return ObserverState(x=None if self._x is None else self._x.copy(), block=self._block.copy(),
                             count=self._count, steps=self._steps)

    @state.setter
    def state(self, state: ObserverState) -> None:
        if state.x is not None and state.x.shape != (self.spec.state_size,):
            raise ObserverError(f"The saved state has {state.x.size} values; this model's has {self.spec.state_size}.")
        if not 0 <= state.count < self.spec.downsample:
            raise ObserverError(f"The saved state holds {state.count} samples of a model step of {self.spec.downsample}.")
        self._x = None if state.x is None else np.asarray(state.x, np.float32).copy()
        self._block, self._count, self._steps = np.asarray(state.block, np.float64).copy(), state.count, state.steps

    @classmethod
    def from_model(cls, model: ObserverModel, state: ObserverState | None = None) -> "Observer":
        """The JAX observer: the two programs of :func:`observer_programs`, jitted."""
        start, update = (jax.jit(f) for f in observer_programs(model))
        return cls(model.spec, lambda y: np.asarray(start(y)),
                   lambda x, f: tuple(np.asarray(a) for a in update(x, f)), state)

    def resumed(self, state: ObserverState) -> "Observer":
        """Another observer on the same programs, from ``state`` (e.g. one saved with ``to_dict``)."""
        return Observer(self.spec, self.start_program, self.update_program, state)

    def start(self, temperatures) -> None:
        """Start (or re-start) from measured temperatures, °C: ``(P, 4)`` the last ``P`` model steps,
        oldest first, or ``(4,)`` held for all ``P`` (a what-if's start). A raw sample already in the
        current model step stays there."""
        y = np.asarray(temperatures, np.float32)
        P = self.spec.prediction_length
        if y.shape == (len(TARGET_COLS),):
            y = np.repeat(y[None], P, axis=0)
        if y.shape != (P, len(TARGET_COLS)) or not np.isfinite(y).all():
            raise ObserverError(f"The start needs {P} x {len(TARGET_COLS)} finite temperatures in °C "
                                f"({', '.join(TARGET_COLS)}), or 4 held ones; got shape {np.shape(temperatures)}.")
        self._x, self._steps = np.asarray(self.start_program(y), np.float32), 0

    def update(self, sample) -> np.ndarray | None:
        """Take one raw sample: a mapping with the ``MEASURED_COLS`` (Kaggle names, V, A, rpm, Nm, °C)
        or their 8 values in that order. Returns the temperatures ``(4,)`` °C when the sample ends a
        model step, else ``None``."""
        if self._x is None:
            raise ObserverError("The observer has not been started: call start() with measured temperatures.")
        self._block += input_features(_measured(sample))
        self._count += 1
        return self.flush() if self._count == self.spec.downsample else None

    def flush(self) -> np.ndarray | None:
        """End the current model step with the samples it has (the end of a recording: its mean over
        those, as ``frames.downsample_mean`` averages a final partial block); ``None`` when it has none."""
        if self._count == 0 or self._x is None:
            return None
        features = (self._block / self._count).astype(np.float32)
        x, temperatures = self.update_program(self._x, features)
        self._x, self._steps = np.asarray(x, np.float32), self._steps + 1
        self._block[:], self._count = 0.0, 0
        return np.asarray(temperatures)


def _measured(sample) -> np.ndarray:
    """One raw sample as ``(8,)`` float64 in ``MEASURED_COLS`` order; ``ObserverError`` names what is wrong."""
    if isinstance(sample, Mapping):
        missing = [c for c in MEASURED_COLS if c not in sample]
        if missing:
            raise ObserverError(f"The sample lacks {', '.join(missing)}.")
        sample = [sample[c] for c in MEASURED_COLS]
    try:
        row = np.asarray(sample, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ObserverError(f"A sample holds {len(MEASURED_COLS)} numbers ({', '.join(MEASURED_COLS)}).") from None
    if row.shape != (len(MEASURED_COLS),):
        raise ObserverError(f"A sample holds {len(MEASURED_COLS)} numbers ({', '.join(MEASURED_COLS)}); got {row.size}.")
    if not np.isfinite(row).all():
        raise ObserverError(f"A sample holds a value that is not a finite number: {list(row)}.")
    return row
