"""Where a run errs, on its test windows, beside persistence and the linear baseline on the same windows:

* the RMSE at each step ``k`` inside the window, per target (``metrics.rmse_by_step``);
* the error binned by operating point: motor speed x torque, and coolant temperature, with the
  number of test samples in each bin and the bins that the training profiles never visited;
* the windows ranked by their largest error ``l_inf``;
* one plain sentence per target: better or worse than each baseline, and at which steps it loses;
  and one more for each target whose error grows with k faster than the linear model's (the slope
  of its RMSE against k, :func:`growth_slopes`).

A *sample* is one estimated step of one test window (``n_windows * L`` of them). The Explorer's
"Where it errs" page and ``complexndm diagnose`` both show :func:`run_anatomy`'s numbers.

The anatomy of a checkpoint is computed once and kept in its run folder (:func:`cached_run_anatomy`,
``anatomy-<checkpoint>.npz``, written atomically when training ends and whenever it is missing). The
file records a key (:func:`anatomy_key`: the checkpoint's and the linear baseline's bytes, the
config, the data's fingerprint, the binning): a different data file, a retrained checkpoint or
another binning does not match it and is computed again, so the page never shows stale numbers.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile
from dataclasses import dataclass

import numpy as np

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.data import baselines
from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, Split
from complexndm_core.data.horizon import errors_by_step
from complexndm_core.model.metrics import TEMPERATURE_SCALE
from complexndm_core.readouts.diagnostics import estimate_profile, pair_contributions
from complexndm_core.readouts.experiment import (
    RunData,
    cached_frame,
    data_fingerprint,
    load_run,
    prepare_data,
    run_linear,
)
from complexndm_core.readouts.report import contributions_kelvin
from complexndm_core.runs.folder import Run, data_cache_dir
from complexndm_core.training.step import predict_split

MODEL, PERSISTENCE, LINEAR = "complexNDM", "persistence", "linear"
METHODS = (MODEL, PERSISTENCE, LINEAR)
OPERATING = {"speed": "motor_speed", "torque": "torque", "coolant": "coolant"}   # axis -> input column
UNITS = {"speed": "rpm", "torque": "Nm", "coolant": "°C"}
N_BINS = 8                     # bins per operating axis
N_WORST = 10                   # windows in the worst-window ranking
FORMAT = 1                     # of the saved anatomy file: another format never matches a key


@dataclass(frozen=True)
class WindowSet:
    """Every test window's estimates and truth (normalised, as the core evaluates them), and the
    operating point of every sample."""
    estimates: dict            # method -> (n, L, n_targets) normalised (temperature / 100 °C)
    y: np.ndarray              # (n, L, n_targets) measured, normalised
    operating: dict            # axis -> (n, L) physical value at each estimated step
    train_operating: dict      # axis -> (T_train,) physical value at every row of the training profiles
    profile_ids: np.ndarray    # (n,) profile of each window
    first_steps: np.ndarray    # (n,) the window's first estimated step, counted in its profile
    prediction_length: int
    dt_s: float

    def errors_K(self, method: str) -> np.ndarray:
        """Estimate minus measurement of ``method``, K: ``(n, L, n_targets)`` float64."""
        return (np.asarray(self.estimates[method], np.float64) - np.asarray(self.y, np.float64)) * TEMPERATURE_SCALE

    def window_c(self, i: int) -> tuple[dict, np.ndarray]:
        """Window ``i`` in °C: ``({method: (L, n_targets)}, measured (L, n_targets))``."""
        return ({m: np.asarray(v[i], np.float64) * TEMPERATURE_SCALE for m, v in self.estimates.items()},
                np.asarray(self.y[i], np.float64) * TEMPERATURE_SCALE)


def _physical(split: Split, scales: dict, rows: np.ndarray | None = None) -> dict:
    """Each operating axis in physical units at ``rows`` of the split (every row when ``None``)."""
    u = split.u_all if rows is None else split.u_all[rows]
    return {axis: np.asarray(u[..., INPUT_COLS.index(col)], np.float64) * scales[col]
            for axis, col in OPERATING.items()}


def run_windows(run, which: str = "best", frame=None) -> WindowSet:
    """A run's model and both baselines over its test windows (the windows of ``summary.json``)."""
    run = Run(run)
    return _windows(run, load_run(run, which, frame))


def _windows(run: Run, loaded: RunData) -> WindowSet:
    config, info, scales = loaded.config, {**loaded.info, "scales": loaded.scales}, loaded.scales
    data = prepare_data(config.replace(num_samples=1), info, scales=scales, frame=loaded.frame)
    test, P, L = data.test, config.prediction_length, config.estimation_length
    y_hat, y = predict_split(loaded.params, test, config)
    base = baselines.baseline_estimates(run_linear(run, config, info, frame=loaded.frame), test, P, L)
    estimates = {MODEL: y_hat, PERSISTENCE: base[PERSISTENCE][0], LINEAR: base[LINEAR][0]}
    rows = test.starts[:, None] + P + np.arange(L)[None, :]
    offsets = np.asarray([test.profile_slices[int(p)][0] for p in test.profile_ids])
    return WindowSet(
        estimates=estimates, y=np.asarray(y), operating=_physical(test, scales, rows),
        train_operating=_physical(data.train, scales), profile_ids=np.asarray(test.profile_ids),
        first_steps=np.asarray(test.starts) - offsets + P, prediction_length=P, dt_s=config.dt_s)


# --------------------------------------------------------------------------- operating-point bins

def bin_edges(values: np.ndarray, train: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """``n_bins + 1`` equal-width edges over the range of the test and training values together."""
    both = np.concatenate([np.ravel(values), np.ravel(train)])
    lo, hi = float(np.min(both)), float(np.max(both))
    if hi <= lo:
        hi = lo + 1.0
    return np.linspace(lo, hi, n_bins + 1)


def bin_index(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The bin of each value, ``[edges[i], edges[i+1])`` with the last bin closed: every value inside
    the edges falls in exactly one bin (values outside are clipped to the end bins)."""
    return np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)


@dataclass(frozen=True)
class Bins:
    """The test samples binned by operating point (one axis, or two: speed x torque)."""
    axes: tuple[str, ...]      # ("speed", "torque") or ("coolant",)
    edges: tuple               # one (n_bins + 1,) array of edges per axis, physical units
    count: np.ndarray          # (n_bins,) * len(axes) test samples in each bin
    visited: np.ndarray        # same shape, bool: the training profiles have a row in the bin
    rmse_K: dict               # method -> (n_bins,) * len(axes) + (n_targets,), NaN where no sample


def operating_bins(w: WindowSet, axes: tuple[str, ...], n_bins: int = N_BINS) -> Bins:
    """The RMSE of every method in each bin of the operating ``axes`` (speed x torque, or coolant)."""
    edges = tuple(bin_edges(w.operating[a], w.train_operating[a], n_bins) for a in axes)
    shape = (n_bins,) * len(axes)
    flat = np.ravel_multi_index([bin_index(w.operating[a].ravel(), e) for a, e in zip(axes, edges)], shape)
    train = np.ravel_multi_index([bin_index(w.train_operating[a], e) for a, e in zip(axes, edges)], shape)
    size = int(np.prod(shape))
    count = np.bincount(flat, minlength=size)
    visited = np.bincount(train, minlength=size) > 0
    n_targets = w.y.shape[-1]
    rmse = {}
    for method in w.estimates:
        sq = w.errors_K(method).reshape(-1, n_targets) ** 2
        sums = np.stack([np.bincount(flat, weights=sq[:, j], minlength=size) for j in range(n_targets)], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            rmse[method] = np.where(count[:, None] > 0, np.sqrt(sums / count[:, None]), np.nan).reshape(
                shape + (n_targets,))
    return Bins(axes=tuple(axes), edges=edges, count=count.reshape(shape), visited=visited.reshape(shape),
                rmse_K=rmse)


# --------------------------------------------------------------------------- the worst windows

def worst_windows(w: WindowSet, n: int = N_WORST) -> list[dict]:
    """The ``n`` test windows with the largest model error ``l_inf`` (K), largest first; each with its
    index, profile, first estimated step (in its profile) and time (h), the target and step ``k`` of
    its largest error, and the ``l_inf`` of both baselines on the same window."""
    err = np.abs(w.errors_K(MODEL))                                           # (n, L, n_targets)
    linf = err.max(axis=(1, 2))
    rows = []
    for i in np.argsort(-linf, kind="stable")[:n]:
        k, j = np.unravel_index(np.argmax(err[i]), err[i].shape)
        rows.append({"window": int(i), "profile": int(w.profile_ids[i]), "first_step": int(w.first_steps[i]),
                     "start_h": float(w.first_steps[i] * w.dt_s / 3600.0), "linf_K": float(linf[i]),
                     "target": TARGET_COLS[j], "k": int(k) + 1,
                     **{f"{m}_linf_K": float(np.abs(w.errors_K(m)[i]).max()) for m in (PERSISTENCE, LINEAR)}})
    return rows


# --------------------------------------------------------------------------- verdicts

def _ranges(ks: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive integers: ``[1, 2, 3, 7]`` -> ``[(1, 3), (7, 7)]``."""
    out = []
    for k in ks:
        if out and k == out[-1][1] + 1:
            out[-1] = (out[-1][0], int(k))
        else:
            out.append((int(k), int(k)))
    return out


def losing_steps(model: np.ndarray, baseline: np.ndarray) -> str:
    """The steps ``k`` (1-based) where the model's RMSE ``(L,)`` is above the baseline's, in words."""
    ks = np.flatnonzero(model > baseline) + 1
    L = len(model)
    if len(ks) == 0:
        return "at no step"
    if len(ks) == L:
        return "at every step"
    runs = _ranges(ks)
    if len(runs) > 3:
        return f"at {len(ks)} of {L} steps, first at k = {ks[0]}"
    return "at k = " + ", ".join(f"{a}" if a == b else f"{a}–{b}" for a, b in runs) + f" of {L}"


def verdict(target: str, whole: dict, by_step: dict) -> str:
    """One plain sentence on ``target``: the model against each baseline over the whole window, and
    at which steps of the window it loses to each."""
    m = whole[MODEL]["per_target"][target]["rmse_K"]
    j = TARGET_COLS.index(target)
    parts = []
    for b, name in ((PERSISTENCE, "persistence"), (LINEAR, "the linear model")):
        r = whole[b]["per_target"][target]["rmse_K"]
        word = "better than" if m < r else "worse than" if m > r else "level with"
        parts.append((f"{word} {name} ({r:.2f} K)", f"to {name} {losing_steps(by_step[MODEL][:, j], by_step[b][:, j])}"))
    return (f"{target}: complexNDM ({m:.2f} K over the whole window) is {parts[0][0]} and {parts[1][0]}; "
            f"it loses {parts[0][1]} and {parts[1][1]}.")


def growth_slopes(rmse_by_step: np.ndarray) -> np.ndarray:
    """How fast the error grows inside the window: the least-squares slope of the RMSE against the
    step k = 1..L, K per step; ``(L, n_targets)`` -> ``(n_targets,)``."""
    r = np.asarray(rmse_by_step, np.float64)
    k = np.arange(1, r.shape[0] + 1, dtype=np.float64) - (r.shape[0] + 1) / 2.0
    return k @ (r - r.mean(axis=0)) / max(float(k @ k), 1e-300)


def drift_sentences(by_step: dict, targets) -> tuple[str, ...]:
    """One sentence per target whose error grows with k faster than the linear model's (a positive
    :func:`growth_slopes` above the linear model's), with both slopes and the error at k = 1 and k = L."""
    model, linear = growth_slopes(by_step[MODEL]), growth_slopes(by_step[LINEAR])
    L = by_step[MODEL].shape[0]
    out = []
    for j, t in enumerate(targets):
        if model[j] > 0 and model[j] > linear[j]:
            first, last, lin_last = by_step[MODEL][0, j], by_step[MODEL][-1, j], by_step[LINEAR][-1, j]
            where = "still below" if last < lin_last else "above" if last > lin_last else "level with"
            out.append(f"{t}: complexNDM's error grows with the step k in the window, {1e3 * model[j]:.2f} mK a "
                       f"step ({first:.2f} K at k = 1, {last:.2f} K at k = {L}), faster than the linear model's "
                       f"{1e3 * linear[j]:.2f} mK a step; at k = {L} it is {where} the linear model's "
                       f"{lin_last:.2f} K.")
    return tuple(out)


# --------------------------------------------------------------------------- all of it

@dataclass(frozen=True)
class Anatomy:
    targets: tuple[str, ...]
    by_step: dict              # method -> (L, n_targets) RMSE K at step k = 1..L
    whole: dict                # method -> Table III metrics over every test sample
    speed_torque: Bins
    coolant: Bins
    worst: list                # worst_windows rows
    verdicts: tuple[str, ...]  # one sentence per target
    n_windows: int
    worst_estimates: dict      # method -> (n_worst, L, n_targets) normalised, the worst windows in order
    worst_y: np.ndarray        # (n_worst, L, n_targets) their measurements, normalised
    worst_terms_K: np.ndarray | None = None   # (n_worst, L, n_modes, n_targets) each mode's term, K
    windows: WindowSet | None = None          # every test window (None when read from the run folder)

    def worst_window_c(self, i: int) -> tuple[dict, np.ndarray]:
        """The ``i``-th worst window in °C: ``({method: (L, n_targets)}, measured (L, n_targets))``."""
        return ({m: np.asarray(v[i], np.float64) * TEMPERATURE_SCALE for m, v in self.worst_estimates.items()},
                np.asarray(self.worst_y[i], np.float64) * TEMPERATURE_SCALE)

    @property
    def drift(self) -> tuple[str, ...]:
        """:func:`drift_sentences`: the targets whose error grows with k faster than the linear model's."""
        return drift_sentences(self.by_step, self.targets)

    def table_at(self, ks) -> list[dict]:
        """Rows ``{method, k, <target>: RMSE K}`` at each step ``k`` in ``ks``, then the whole window (k = "all")."""
        L = self.by_step[MODEL].shape[0]
        bad = [k for k in ks if not 1 <= int(k) <= L]
        if bad:
            raise ValueError(f"a step k must be in 1 .. {L} (got {bad[0]})")
        rows = [{"method": m, "k": int(k), **{t: float(self.by_step[m][int(k) - 1, j]) for j, t in
                                              enumerate(self.targets)}} for k in ks for m in METHODS]
        rows += [{"method": m, "k": "all", **{t: self.whole[m]["per_target"][t]["rmse_K"] for t in self.targets}}
                 for m in METHODS]
        return rows

    def to_dict(self, ks=()) -> dict:
        """Plain JSON-safe numbers (what ``complexndm diagnose --json`` prints)."""
        def bins(b: Bins) -> dict:
            return {"axes": list(b.axes), "edges": [e.tolist() for e in b.edges], "count": b.count.tolist(),
                    "visited": b.visited.tolist(),
                    "rmse_K": {m: np.where(np.isnan(v), None, v).tolist() for m, v in b.rmse_K.items()}}
        return {"targets": list(self.targets), "n_windows": self.n_windows,
                "by_step_rmse_K": {m: v.tolist() for m, v in self.by_step.items()},
                "whole": self.whole, "table": self.table_at(ks), "speed_torque": bins(self.speed_torque),
                "coolant": bins(self.coolant), "worst": self.worst, "verdicts": list(self.verdicts),
                "growth_slopes_K_per_step": {m: growth_slopes(v).tolist() for m, v in self.by_step.items()},
                "drift": list(self.drift)}


def anatomy(w: WindowSet, n_bins: int = N_BINS, n_worst: int = N_WORST) -> Anatomy:
    """Every read-out of the module from a run's test windows."""
    targets = TARGET_COLS[:w.y.shape[-1]]
    by_step = errors_by_step({m: (v, w.y) for m, v in w.estimates.items()})
    whole = {m: baselines.metrics_of(v, w.y) for m, v in w.estimates.items()}
    worst = worst_windows(w, n_worst)
    pick = np.asarray([r["window"] for r in worst], np.int64)
    return Anatomy(targets=targets, by_step=by_step, whole=whole,
                   speed_torque=operating_bins(w, ("speed", "torque"), n_bins),
                   coolant=operating_bins(w, ("coolant",), n_bins), worst=worst,
                   verdicts=tuple(verdict(t, whole, by_step) for t in targets), n_windows=int(w.y.shape[0]),
                   worst_estimates={m: np.asarray(v)[pick] for m, v in w.estimates.items()},
                   worst_y=np.asarray(w.y)[pick], windows=w)


def worst_terms(loaded: RunData, worst: list[dict]) -> np.ndarray:
    """Each mode's term (a mode with its conjugate, ``diagnostics.pair_contributions``) in each
    temperature over each of the ``worst`` windows, K: ``(n_worst, L, n_modes, n_targets)``. The
    windows' states come from the whole-profile estimate of their profile (``estimate_profile``,
    the Predictions page's windows, which the test windows are: tiled by L from step P)."""
    L = loaded.config.estimation_length
    states = {}
    for pid in sorted({r["profile"] for r in worst}):
        u, y = loaded.profile(pid)
        states[pid] = estimate_profile(loaded.params, loaded.config, u, y).states
    out = [pair_contributions(contributions_kelvin(loaded.params, states[r["profile"]][r["first_step"]:
                                                                                       r["first_step"] + L],
                                                   loaded.scales)) for r in worst]
    return np.stack(out) if out else np.zeros((0, L, loaded.config.n_unique, len(TARGET_COLS)))


def run_anatomy(run, which: str = "best", frame=None, n_bins: int = N_BINS, n_worst: int = N_WORST) -> Anatomy:
    """:func:`anatomy` of a run folder's ``which`` parameters on its test windows, with the worst
    windows' mode terms (:func:`worst_terms`)."""
    run = Run(run)
    loaded = load_run(run, which, frame)
    a = anatomy(_windows(run, loaded), n_bins, n_worst)
    return dataclasses.replace(a, worst_terms_K=worst_terms(loaded, a.worst))


# --------------------------------------------------------------------------- kept in the run folder

def anatomy_file(which: str) -> str:
    """The file name of a checkpoint's saved anatomy in its run folder."""
    return f"anatomy-{which}.npz"


def anatomy_key(run, which: str, fingerprint: str, n_bins: int = N_BINS, n_worst: int = N_WORST) -> str:
    """What a saved anatomy was computed from, as a digest: the file format, the checkpoint's and the
    linear baseline's bytes, the config, the data (``fingerprint``: ``experiment.data_fingerprint``)
    and the binning. Any change among them is another key."""
    run = Run(run)
    h = hashlib.sha256(json.dumps({"format": FORMAT, "which": which, "config": run.config().to_dict(),
                                   "data": fingerprint, "n_bins": int(n_bins), "n_worst": int(n_worst)},
                                  sort_keys=True).encode())
    for name in (f"{which}.npz", baselines.LINEAR_FILE):
        path = run.file(name)
        h.update(path.read_bytes() if path.exists() else b"-")
    return h.hexdigest()


def _bins_arrays(prefix: str, b: Bins) -> dict:
    return {f"{prefix}/count": b.count, f"{prefix}/visited": b.visited,
            **{f"{prefix}/edges/{i}": e for i, e in enumerate(b.edges)},
            **{f"{prefix}/rmse/{m}": v for m, v in b.rmse_K.items()}}


def _bins_from(z: dict, prefix: str, axes) -> Bins:
    return Bins(axes=tuple(axes), edges=tuple(z[f"{prefix}/edges/{i}"] for i in range(len(axes))),
                count=z[f"{prefix}/count"], visited=z[f"{prefix}/visited"],
                rmse_K={m: z[f"{prefix}/rmse/{m}"] for m in METHODS})


def save_anatomy(path, a: Anatomy, key: str) -> None:
    """Write ``a`` (everything but the full ``windows``) to ``path`` atomically as an npz that loads
    without pickle: the arrays as they are, the rest as one JSON text with ``key``."""
    meta = {"key": key, "format": FORMAT, "targets": list(a.targets), "whole": a.whole, "worst": a.worst,
            "verdicts": list(a.verdicts), "n_windows": a.n_windows,
            "axes": {"st": list(a.speed_torque.axes), "cool": list(a.coolant.axes)}}
    arrays = {**{f"by_step/{m}": v for m, v in a.by_step.items()},
              **{f"worst/{m}": v for m, v in a.worst_estimates.items()}, "worst/y": a.worst_y,
              **_bins_arrays("st", a.speed_torque), **_bins_arrays("cool", a.coolant)}
    if a.worst_terms_K is not None:
        arrays["worst/terms"] = a.worst_terms_K
    buf = io.BytesIO()
    np.savez(buf, meta=np.asarray(json.dumps(meta, allow_nan=True)), **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_anatomy(path, key: str) -> Anatomy | None:
    """The anatomy saved at ``path`` when it was saved with ``key``; ``None`` when the file is missing,
    unreadable or of another key (then it is to be computed again)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            z = {k: f[k] for k in f.files}
        meta = json.loads(str(z["meta"]))
        if meta.get("key") != key or meta.get("format") != FORMAT:
            return None
        return Anatomy(targets=tuple(meta["targets"]), by_step={m: z[f"by_step/{m}"] for m in METHODS},
                       whole=meta["whole"], speed_torque=_bins_from(z, "st", meta["axes"]["st"]),
                       coolant=_bins_from(z, "cool", meta["axes"]["cool"]), worst=meta["worst"],
                       verdicts=tuple(meta["verdicts"]), n_windows=int(meta["n_windows"]),
                       worst_estimates={m: z[f"worst/{m}"] for m in METHODS}, worst_y=z["worst/y"],
                       worst_terms_K=z.get("worst/terms"))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def cached_run_anatomy(run, which: str = "best", frame=None, n_bins: int = N_BINS, n_worst: int = N_WORST,
                       fingerprint: str | None = None) -> Anatomy:
    """:func:`run_anatomy`, read from the run folder's :func:`anatomy_file` when its key matches,
    else computed and written there (a folder that cannot be written is left as it is).

    ``frame`` is the raw frame or a function returning it, called only when the anatomy is computed;
    ``fingerprint`` the data's (``experiment.data_fingerprint`` of the run's data record when None).
    """
    run = Run(run)
    key = anatomy_key(run, which, fingerprint or data_fingerprint(run.data_info()), n_bins, n_worst)
    path = run.file(anatomy_file(which))
    saved = load_anatomy(path, key)
    if saved is not None:
        return saved
    a = run_anatomy(run, which, frame() if callable(frame) else frame, n_bins, n_worst)
    try:
        save_anatomy(path, a, key)
    except OSError:
        pass
    return a


def default_steps(estimation_length: int) -> tuple[int, ...]:
    """The steps the tables show unless asked: the first, a quarter, the middle and the last."""
    L = int(estimation_length)
    return tuple(sorted({1, max(1, L // 4), max(1, L // 2), L}))


def text_report(a: Anatomy, ks=None) -> str:
    """The anatomy as plain-text tables (``complexndm diagnose``)."""
    L = a.by_step[MODEL].shape[0]
    ks = default_steps(L) if ks is None else ks
    width = max(len(t) for t in a.targets) + 2
    head = f"{'method':<13}{'k':>6}" + "".join(f"{t:>{width}}" for t in a.targets)
    lines = [f"RMSE (K) by step k in the window, {a.n_windows} test windows of L = {L}", head]
    for r in a.table_at(ks):
        lines.append(f"{r['method']:<13}{str(r['k']):>6}" + "".join(f"{r[t]:>{width}.3f}" for t in a.targets))
    lines += ["", *a.verdicts, *a.drift, ""]
    st = a.speed_torque
    seen = st.count > 0
    unvisited = seen & ~st.visited
    n_un = int(st.count[unvisited].sum())
    lines.append(f"Speed x torque: {int(seen.sum())} of {st.count.size} bins hold test samples; "
                 f"{int(unvisited.sum())} of them were never visited by the training profiles "
                 f"({n_un} of {int(st.count.sum())} samples).")
    for label, mask in (("visited", st.visited & seen), ("never visited", unvisited)):
        if mask.any():
            rm = np.sqrt(np.nansum(st.rmse_K[MODEL][mask] ** 2 * st.count[mask][:, None], axis=0)
                         / st.count[mask].sum())
            lines.append(f"  complexNDM RMSE (K) in the {label} bins: "
                         + ", ".join(f"{t} {v:.3f}" for t, v in zip(a.targets, rm)))
    c = a.coolant
    lines += ["", "complexNDM RMSE (K) by coolant temperature:",
              f"{'coolant (°C)':<17}{'samples':>8}  trained" + "".join(f"{t:>{width}}" for t in a.targets)]
    e = c.edges[0]
    for i in range(c.count.shape[0]):
        vals = "".join(f"{v:>{width}.3f}" if np.isfinite(v) else f"{'-':>{width}}" for v in c.rmse_K[MODEL][i])
        lines.append(f"{f'{e[i]:.1f} .. {e[i + 1]:.1f}':<17}{int(c.count[i]):>8}  "
                     f"{'yes' if c.visited[i] else 'NO':>7}{vals}")
    lines += ["", "Worst windows by l_inf (K):",
              f"{'window':>7}{'profile':>8}{'step':>7}{'at h':>7}{'l_inf':>9}  {'target':<16}{'k':>4}"
              f"{'persistence':>13}{'linear':>9}"]
    for r in a.worst:
        lines.append(f"{r['window']:>7}{r['profile']:>8}{r['first_step']:>7}{r['start_h']:>7.2f}{r['linf_K']:>9.3f}  "
                     f"{r['target']:<16}{r['k']:>4}{r['persistence_linf_K']:>13.3f}{r['linear_linf_K']:>9.3f}")
    return "\n".join(lines)


def after_training(run_dir, which: str = "best") -> Anatomy:
    """What a run's trainer (``complexndm train``, the app's Train page) calls when the final
    evaluation is done: the checkpoint's anatomy saved in the run folder, the data through the data
    cache (``runs.data_cache_dir``), so the Where it errs page opens on it at once."""
    run = Run(run_dir)
    info = run.data_info()
    return cached_run_anatomy(run, which, frame=lambda: cached_frame(info, data_cache_dir()))
