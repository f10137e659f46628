"""Model surgery: edits of a trained complexNDM's parameters, the mode ablation curve, and an edited
model saved as a run of its own.

Eq. 11 is diagonal, so every state evolves on its own and the estimate is a sum of one term per state:

    x_{0,n} = f0(y_past)_n,   x_{t,n} = lambda_n x_{t-1,n} + fu(u_t)_n,   y_t = sum_n Re(C[n, :] x_{t,n})

A *mode* here is one unique eigenvalue ``lambda_i`` with its conjugate: the states ``i`` and
``i + N/2`` (the order of ``eigen.eigenvalues``), ``i = 0 .. N/2 - 1``. The edits:

``remove i``
    Zero rows ``i`` and ``i + N/2`` of ``C`` and the same output columns (weights and biases, real
    and imaginary) of ``f0`` and ``fu``. The two states then stay exactly 0 at every step
    (``x_0 = 0``, and ``0 * lambda + 0 = 0``), and their terms ``Re(C[n, :] x_n)`` leave the
    estimate, which becomes the sum of the other states' terms. Zeroing ``C``'s rows alone gives
    the same estimates (the modes are decoupled); zeroing the encoders' columns too makes the hidden
    states say so (the Rerun viewer shows the mode at 0). ``lambda_i`` is kept. The read-out has no
    bias, so a model with every mode removed estimates 0 in normalised units (0 °C): what is left is
    the bias of eq. 11's read-out, which is none.
``move i r phi``
    ``v_log_i = log(-ln r)``, ``theta_log_i = log(phi)``: the eigenvalue becomes ``r e^{i phi}`` and
    its conjugate ``r e^{-i phi}``; ``0 < r < 1`` (stable, Theorem 1) and ``0 < phi <= 2 pi`` (the
    phase is stored as a log). ``f0``, ``fu`` and ``C`` are kept: the mode's input and read-out stay,
    only its dynamics change.
``scale i s``
    Rows ``i`` and ``i + N/2`` of ``C`` times ``s``: the mode's term in every temperature times ``s``.

Edits are text (``"remove 3"``, ``"move 3 0.95 0.05"``, ``"scale 3 0.5"``), applied in order to the
unedited parameters by :func:`apply_edits`; an edited run records them in ``Config.edits``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core import runs
from complexndm_core.data import baselines
from complexndm_core.data.frames import TARGET_COLS, Split, gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import V_MIN
from complexndm_core.model.metrics import TEMPERATURE_SCALE
from complexndm_core.model.network import apply_model
from complexndm_core.readouts.diagnostics import mode_shares
from complexndm_core.readouts.experiment import evaluate_with_curves
from complexndm_core.runs.writer import RunFolder
from complexndm_core.training.step import chunked_starts

OPS = {"remove": 0, "move": 2, "scale": 1}    # edit -> how many numbers follow the mode index


@dataclass(frozen=True)
class Edit:
    op: str                   # "remove", "move" or "scale"
    mode: int                 # unique eigenvalue i: the states i and i + N/2
    values: tuple[float, ...] = ()   # move: (|lambda|, phase in rad); scale: (factor,)

    def text(self) -> str:
        """The edit as ``Config.edits`` records it (:func:`parse_edit` reads it back)."""
        return " ".join([self.op, str(self.mode)] + [repr(float(v)) for v in self.values])


def parse_edit(text: str, n_unique: int) -> Edit:
    """An edit of a model with ``n_unique`` modes from its text; ``ValueError`` names what is wrong."""
    parts = str(text).split()
    if not parts or parts[0] not in OPS:
        raise ValueError(f"an edit starts with one of {', '.join(OPS)} (got {text!r})")
    op = parts[0]
    if len(parts) != 2 + OPS[op]:
        raise ValueError(f"the edit {op!r} takes a mode and {OPS[op]} number(s) (got {text!r})")
    try:
        mode, values = int(parts[1]), tuple(float(v) for v in parts[2:])
    except ValueError:
        raise ValueError(f"the edit {text!r} holds something that is not a number") from None
    if not 0 <= mode < n_unique:
        raise ValueError(f"mode {mode} does not exist: the model has modes 0 to {n_unique - 1} (got {text!r})")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"the edit {text!r} holds a number that is not finite")
    if op == "move" and not (0.0 < values[0] < 1.0 and 0.0 < values[1] <= 2 * math.pi):
        raise ValueError(f"a moved eigenvalue needs 0 < |λ| < 1 and 0 < phase <= 2π rad (got {text!r})")
    return Edit(op, mode, values)


def n_modes(params) -> int:
    """Number of modes (unique eigenvalues) of a parameter tree."""
    return int(params["v_log"].shape[0])


def _state_mask(keep: jax.Array) -> jax.Array:
    """Per-mode factors ``(n_unique,)`` -> per-state ``(2 n_unique,)`` (each mode and its conjugate)."""
    return jnp.concatenate([keep, keep])


def mask_modes(params: dict, keep: jax.Array) -> dict:
    """``params`` with each mode's ``C`` rows and ``f0``/``fu`` output columns times ``keep[i]``
    (``(n_unique,)``, 1 keeps, 0 removes: :data:`remove`). Multiplying by 1 is exact, so a mask of
    ones gives the estimates bit for bit; pure and vmappable over stacked masks."""
    m = _state_mask(jnp.asarray(keep, params["C"]["w_re"].dtype))

    def out_layer(o):
        return {"w_re": o["w_re"] * m[None, :], "w_im": o["w_im"] * m[None, :], "b_re": o["b_re"] * m,
                "b_im": o["b_im"] * m}

    f0 = {**params["f0"], "out": out_layer(params["f0"]["out"])}
    if "lin" in f0:                                  # Config.f0_linear: its columns are the states' too
        f0["lin"] = {k: v * m[None, :] for k, v in f0["lin"].items()}
    return {**params, "f0": f0,
            "fu": {**params["fu"], "out": out_layer(params["fu"]["out"])},
            "C": {k: v * m[:, None] for k, v in params["C"].items()}}


@dataclass(frozen=True)
class EditArrays:
    """Any list of edits as four per-mode arrays, each ``(n_unique,)``: what :func:`edit_params` applies."""
    keep: np.ndarray           # 1 keeps the mode, 0 removes it (mask_modes)
    v_log: np.ndarray          # the eigenvalue parameters after the moves
    theta_log: np.ndarray
    c_scale: np.ndarray        # the product of the mode's scale factors


def edit_arrays(params: dict, edits) -> EditArrays:
    """Reduce ``edits`` (texts or :class:`Edit`, in order) to :class:`EditArrays`: removals and scales
    multiply, a later move of a mode replaces an earlier one; the same result as applying them one by one."""
    n = n_modes(params)
    dtype = np.asarray(params["v_log"]).dtype
    keep, scale = np.ones(n, dtype), np.ones(n, dtype)
    v_log, theta_log = np.array(params["v_log"], dtype), np.array(params["theta_log"], dtype)
    for e in edits:
        e = e if isinstance(e, Edit) else parse_edit(e, n)
        if e.op == "remove":
            keep[e.mode] = 0.0
        elif e.op == "move":
            magnitude, phase = e.values
            v_log[e.mode] = math.log(max(-math.log(magnitude), V_MIN))
            theta_log[e.mode] = math.log(phase)
        else:
            scale[e.mode] *= e.values[0]
    return EditArrays(keep=keep, v_log=v_log, theta_log=theta_log, c_scale=scale)


@jax.jit
def edit_params(params: dict, keep, v_log, theta_log, c_scale) -> dict:
    """``params`` with :class:`EditArrays`' fields applied: one compiled function for every edit of a
    model's shapes, so that an edit costs no compile. Multiplying by 1 is exact, so no edit gives the
    parameters bit for bit."""
    edited = mask_modes(params, keep)
    m = _state_mask(jnp.asarray(c_scale, params["C"]["w_re"].dtype))
    return {**edited, "v_log": jnp.asarray(v_log, params["v_log"].dtype),
            "theta_log": jnp.asarray(theta_log, params["theta_log"].dtype),
            "C": {k: v * m[:, None] for k, v in edited["C"].items()}}


def apply_edits(params: dict, edits) -> dict:
    """``params`` with ``edits`` (texts or :class:`Edit`) applied in order; pure."""
    a = edit_arrays(params, edits)
    return edit_params(params, a.keep, a.v_log, a.theta_log, a.c_scale)


# --------------------------------------------------------------------------- the mode ablation curve

@dataclass(frozen=True)
class Ablation:
    order: np.ndarray          # (n_unique,) modes by their share, largest first
    share: np.ndarray          # (n_unique,) each mode's share (both states, mean over the targets)
    kept: np.ndarray           # (n_unique + 1,) k = 0 .. n_unique: how many of the largest modes are kept
    rmse_K: np.ndarray         # (n_unique + 1, n_targets) test RMSE with the k largest modes kept
    rmse_all_K: np.ndarray     # (n_unique + 1,) over all targets
    targets: tuple[str, ...]


@partial(jax.jit, static_argnames=("config",))
def _windows_states(params, u_all, y_all, starts, config: Config):
    y_past, u, _ = gather_windows(u_all, y_all, starts, config.prediction_length, config.estimation_length)
    return apply_model(params, y_past, u, config)[1][:, 1:]


@partial(jax.jit, static_argnames=("config",))
def _masked_windows(params, masks, u_all, y_all, starts, config: Config):
    """Estimates of every mask ``(K, n_unique)`` in one compiled call: ``(K, B, L, n_targets)``, and the truth."""
    y_past, u, y = gather_windows(u_all, y_all, starts, config.prediction_length, config.estimation_length)
    run = lambda m: apply_model(mask_modes(params, m), y_past, u, config)[0]   # noqa: E731
    return jax.vmap(run)(masks), y


def pair_shares(params, split: Split, config: Config) -> np.ndarray:
    """Each mode's share over ``split``'s windows: :func:`diagnostics.mode_shares` of both its states,
    averaged over the targets: ``(n_unique,)``, summing to 1."""
    u_all, y_all = jnp.asarray(split.u_all), jnp.asarray(split.y_all)
    states = [np.asarray(_windows_states(params, u_all, y_all, s, config))[:n].reshape(-1, config.n_state)
              for s, n in chunked_starts(split.starts)]
    shares = mode_shares(params, np.concatenate(states)).mean(axis=1)        # (n_state,)
    half = config.n_unique
    return shares[:half] + shares[half:]


def ablation_curve(params, split: Split, config: Config) -> Ablation:
    """The test RMSE when only the ``k`` modes with the largest shares are kept, for every ``k``
    (the reduced-order question: how many modes does this motor need?). All ``n_unique + 1`` masked
    models run in one compiled, vmapped evaluation per chunk of windows."""
    share = pair_shares(params, split, config)
    order = np.argsort(-share, kind="stable")
    n = config.n_unique
    masks = np.zeros((n + 1, n), np.float32)
    for k in range(1, n + 1):
        masks[k, order[:k]] = 1.0
    u_all, y_all, masks = jnp.asarray(split.u_all), jnp.asarray(split.y_all), jnp.asarray(masks)
    sq, count = np.zeros((n + 1, config.n_targets)), 0
    for s, m in chunked_starts(split.starts):
        y_hat, y = _masked_windows(params, masks, u_all, y_all, s, config)
        err = (np.asarray(y_hat, np.float64)[:, :m] - np.asarray(y, np.float64)[None, :m]) * TEMPERATURE_SCALE
        sq += np.sum(err ** 2, axis=(1, 2))
        count += m * config.estimation_length
    return Ablation(order=order, share=share, kept=np.arange(n + 1), rmse_K=np.sqrt(sq / count),
                    rmse_all_K=np.sqrt(sq.sum(axis=1) / (count * config.n_targets)),
                    targets=TARGET_COLS[:config.n_targets])


# --------------------------------------------------------------------------- an edited model as a run

COPIED = ("data.json", "init.npz", baselines.LINEAR_FILE, "metrics.jsonl", "snapshots.jsonl")


def save_edited_run(parent, which: str, edits, out_dir) -> runs.Run:
    """Write the parent run's ``which`` parameters with ``edits`` applied as a new run folder
    ``out_dir`` (claimed as training claims one; it must not hold files yet).

    Its ``config.json`` is the parent's with the edits appended to ``Config.edits``; ``best.npz`` and
    ``last.npz`` hold the edited parameters; the data record, ``init.npz``, the linear baseline and
    the parent's training logs are copied (they describe the training the edit starts from); its
    ``summary.json`` is a fresh evaluation (:func:`experiment.evaluate_run`) on the test windows,
    with both baselines. ``ValueError`` (a ``RunFolderError`` or the edit's) names the cause.
    """
    parent = runs.Run(parent)
    config = parent.config()
    texts = tuple(parse_edit(e, config.n_unique).text() if not isinstance(e, Edit) else e.text() for e in edits)
    if not texts:
        raise ValueError("there is no edit to save: remove, move or scale a mode first")
    params = apply_edits(parent.params(which), texts)
    t0 = time.perf_counter()
    out = runs.Run(runs.claim_run(out_dir))
    folder = RunFolder(out)
    try:
        folder.copy_from(parent, COPIED)
        folder.write_model(config.replace(edits=config.edits + texts), params)
        summary, curves = evaluate_with_curves(out.path)
        origin = {"edited_from": str(Path(parent.path).resolve()), "edited_checkpoint": which,
                  "edits": list(config.edits + texts)}
        folder.close({**summary, "n_params": sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(params)),
                      "wall_s": time.perf_counter() - t0, **origin}, curves,
                     "finished", f"edited from {Path(parent.path).name} ({which}): {'; '.join(texts)}")
    finally:
        runs.release_run(out.path)
    return out
