"""The paper's claims about its experiments, each put to a test with ``scipy.stats``.

Two kinds of comparison, of test errors (lower is better):

* :func:`compare_independent`: two groups of models with independent seeds (two Table II cells).
  One-sided Mann-Whitney U (``scipy.stats.mannwhitneyu``, ``alternative="less"``: the claimed-better
  group has the lower errors). Effect size: the difference of means ``mean(worse) - mean(better)``
  with a bootstrap 95 % interval (``scipy.stats.bootstrap``, each group resampled on its own), and
  the probability of superiority ``A = P(better < worse) + P(tie) / 2 = 1 - U / (n_1 n_2)``.
* :func:`compare_paired`: the same seeds trained two ways (Fig. 9's ``Q = 0`` and ``Q = 0.1``, same
  initialisation and batches). One-sided Wilcoxon signed-rank (``scipy.stats.wilcoxon`` on
  ``better - worse``, ``alternative="less"``). Effect size: the mean paired difference
  ``mean(worse - better)`` with a bootstrap 95 % interval (``paired=True``), and the share of
  seeds in which the claimed-better one is lower.
* :func:`compare_paired_variance`: whether the claimed-better of two paired samples has the smaller
  variance: Pitman-Morgan, ``var(a) < var(b)`` exactly when ``corr(a + b, a - b) < 0``, one-sided
  Pearson test (``scipy.stats.pearsonr``, ``alternative="less"``). Effect size: the variance ratio
  ``var(b) / var(a)`` (ddof = 1) with a paired bootstrap 95 % interval.

Each returns a :func:`verdict`: ``"holds"`` where the one-sided p-value is below ``alpha``,
``"reversed"`` where the opposite one-sided test is, else ``"not significant"``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

ALPHA = 0.05
N_RESAMPLES = 2000


def verdict(p: float, p_reverse: float, alpha: float = ALPHA) -> str:
    """``"holds"`` if ``p < alpha``, ``"reversed"`` if ``p_reverse < alpha``, else ``"not significant"``."""
    if p < alpha:
        return "holds"
    if p_reverse < alpha:
        return "reversed"
    return "not significant"


def _finite(x) -> np.ndarray:
    x = np.asarray([v for v in x if v is not None], np.float64).ravel()
    return x[np.isfinite(x)]


def _interval(res) -> list[float]:
    lo, hi = res.confidence_interval
    return [float(lo), float(hi)]


def _mean_diff(better, worse, axis=-1):
    return np.mean(worse, axis=axis) - np.mean(better, axis=axis)


def compare_independent(better, worse, *, seed: int = 0, alpha: float = ALPHA,
                        n_resamples: int = N_RESAMPLES) -> dict:
    """The claim "``better`` has lower errors than ``worse``" on two independent samples ``(n_1,)``, ``(n_2,)``.

    Returns ``{"test": "Mann-Whitney U (one-sided)", "n": [n_1, n_2], "U", "p", "p_reverse",
    "effect": mean(worse) - mean(better), "ci95": [lo, hi], "prob_superiority", "verdict"}``;
    ``None`` when a sample has fewer than two finite values.
    """
    a, b = _finite(better), _finite(worse)
    if a.size < 2 or b.size < 2:
        return None
    less = stats.mannwhitneyu(a, b, alternative="less")
    greater = stats.mannwhitneyu(a, b, alternative="greater")
    boot = stats.bootstrap((a, b), _mean_diff, paired=False, vectorized=True, n_resamples=n_resamples,
                           confidence_level=0.95, method="percentile", rng=np.random.default_rng(seed))
    p, p_rev = float(less.pvalue), float(greater.pvalue)
    return {"test": "Mann-Whitney U (one-sided)", "n": [int(a.size), int(b.size)], "U": float(less.statistic),
            "p": p, "p_reverse": p_rev, "effect": float(_mean_diff(a, b)), "ci95": _interval(boot),
            "prob_superiority": 1.0 - float(less.statistic) / (a.size * b.size), "verdict": verdict(p, p_rev, alpha)}


def _paired_finite(better, worse) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray([np.nan if v is None else v for v in better], np.float64)
    b = np.asarray([np.nan if v is None else v for v in worse], np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired samples need the same length (got {a.size} and {b.size})")
    keep = np.isfinite(a) & np.isfinite(b)
    return a[keep], b[keep]


def compare_paired(better, worse, *, seed: int = 0, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES) -> dict:
    """The claim "``better`` has lower errors than ``worse``" on paired samples ``(n,)`` (pair ``i`` shares seed ``i``).

    Returns ``{"test": "Wilcoxon signed-rank (one-sided)", "n", "W", "p", "p_reverse", "effect":
    mean(worse - better), "ci95", "better_pairs", "verdict"}``; ``None`` with fewer than two pairs
    or when every pair ties.
    """
    a, b = _paired_finite(better, worse)
    d = a - b
    if d.size < 2 or not np.any(d != 0):
        return None
    less = stats.wilcoxon(d, alternative="less")
    greater = stats.wilcoxon(d, alternative="greater")
    boot = stats.bootstrap((a, b), _mean_diff, paired=True, vectorized=True, n_resamples=n_resamples,
                           confidence_level=0.95, method="percentile", rng=np.random.default_rng(seed))
    p, p_rev = float(less.pvalue), float(greater.pvalue)
    return {"test": "Wilcoxon signed-rank (one-sided)", "n": int(d.size), "W": float(less.statistic), "p": p,
            "p_reverse": p_rev, "effect": float(-np.mean(d)), "ci95": _interval(boot),
            "better_pairs": int(np.sum(d < 0)), "verdict": verdict(p, p_rev, alpha)}


def _var_ratio(better, worse, axis=-1):
    return np.var(worse, axis=axis, ddof=1) / np.var(better, axis=axis, ddof=1)


def compare_paired_variance(better, worse, *, seed: int = 0, alpha: float = ALPHA,
                            n_resamples: int = N_RESAMPLES) -> dict:
    """The claim "``better`` has a smaller variance than ``worse``" on paired samples ``(n,)``.

    Pitman-Morgan: ``corr(a + b, a - b) = (var a - var b) / sqrt(var(a + b) var(a - b))``, tested
    below zero with ``scipy.stats.pearsonr``. Returns ``{"test", "n", "r", "p", "p_reverse",
    "effect": var(worse) / var(better), "ci95", "verdict"}``; ``None`` with fewer than three pairs.
    """
    a, b = _paired_finite(better, worse)
    if a.size < 3 or np.ptp(a + b) == 0 or np.ptp(a - b) == 0:
        return None
    less = stats.pearsonr(a + b, a - b, alternative="less")
    greater = stats.pearsonr(a + b, a - b, alternative="greater")
    boot = stats.bootstrap((a, b), _var_ratio, paired=True, vectorized=True, n_resamples=n_resamples,
                           confidence_level=0.95, method="percentile", rng=np.random.default_rng(seed))
    p, p_rev = float(less.pvalue), float(greater.pvalue)
    return {"test": "Pitman-Morgan (Pearson, one-sided)", "n": int(a.size), "r": float(less.statistic), "p": p,
            "p_reverse": p_rev, "effect": float(_var_ratio(a, b)), "ci95": _interval(boot),
            "verdict": verdict(p, p_rev, alpha)}


def reading(result: dict | None) -> str:
    """One line for a claim's test: ``"holds (p = 0.004)"``, ``"not significant (p = 0.31)"``,
    ``"reversed (p = 0.01 the other way)"``, or ``"not tested"``."""
    if not result:
        return "not tested"
    if result["verdict"] == "reversed":
        return f"reversed (p = {_p(result['p_reverse'])} the other way)"
    return f"{result['verdict']} (p = {_p(result['p'])})"


def _p(p: float) -> str:
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def adjusted(pvalues) -> list[float | None]:
    """Benjamini-Hochberg adjusted p-values of a family of tests (``scipy.stats.false_discovery_control``),
    in the input's order; ``None`` stays ``None``."""
    idx = [i for i, p in enumerate(pvalues) if p is not None and math.isfinite(p)]
    out: list[float | None] = [None] * len(pvalues)
    if idx:
        for i, q in zip(idx, stats.false_discovery_control([pvalues[i] for i in idx], method="bh")):
            out[i] = float(q)
    return out
