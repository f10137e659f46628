"""The paper's claims about its experiments, each put to a test with ``scipy.stats``.

Every comparison gives an effect, an interval and a verdict from one and the same rank test, so
the verdict and the interval can never disagree: the claim **holds** exactly when the interval's
lower bound is above zero (its one-sided test at ``alpha`` rejects "no better"), it is
**reversed** exactly when the upper bound is below zero, and it is **not significant** when the
interval holds zero. The interval is the set of shifts the two one-sided tests at ``alpha`` do not
reject, a ``1 - 2 alpha`` (90 %) two-sided interval whose ends are one-sided 95 % bounds.

* :func:`compare_independent`: two groups of models with independent seeds (two Table II cells).
  One-sided Mann-Whitney U with its exact null distribution (no ties; ``scipy.stats.mannwhitneyu``
  gives the same p-value). Effect: the Hodges-Lehmann shift, the median of the ``n_1 n_2``
  differences ``worse_j - better_i``; interval: the Mann-Whitney (Moses) interval, the ``c``-th
  largest and smallest of those differences, ``c`` the smallest count with ``P(U >= c) < alpha``.
  Also the probability of superiority ``A = P(better < worse) + P(tie) / 2 = 1 - U / (n_1 n_2)``.
* :func:`compare_paired`: the same seeds trained two ways (Fig. 9's ``Q = 0`` and ``Q = 0.1``, same
  initialisation and batches). One-sided Wilcoxon signed-rank on ``d = worse - better``, exact null
  distribution. Effect: the Hodges-Lehmann estimate, the median of the Walsh averages
  ``(d_i + d_j) / 2, i <= j``; interval: the Walsh averages' ``c``-th largest and smallest.
* :func:`compare_paired_variance`: whether the claimed-better of two paired samples has the smaller
  variance: Pitman-Morgan, ``var(a) < var(b)`` exactly when ``corr(a + b, a - b) < 0``, one-sided
  Pearson test (``scipy.stats.pearsonr``). Effect: the variance ratio ``var(b) / var(a)`` (ddof = 1);
  interval: the ratios ``rho`` the test of ``var(b) = rho var(a)`` (on ``sqrt(rho) a`` and ``b``) does
  not reject one-sided at ``alpha``, found by bisection; the claim holds exactly when it lies above 1.
* :func:`permutation_contrast`: whether an effect measured on seed-level records is larger in one
  group of seeds than in another (``scipy.stats.permutation_test`` over the seeds' labels; paired
  seeds swap their labels within each seed).

Each returns a :func:`verdict`: ``"holds"``, ``"not significant"`` or ``"reversed"``.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from scipy import stats

ALPHA = 0.05
N_RESAMPLES = 9999        # permutations when the labels have more arrangements than this
VERDICTS = ("holds", "not significant", "reversed")


def verdict(p: float, p_reverse: float, alpha: float = ALPHA) -> str:
    """``"holds"`` if ``p < alpha``, ``"reversed"`` if ``p_reverse < alpha``, else ``"not significant"``."""
    if p < alpha:
        return "holds"
    if p_reverse < alpha:
        return "reversed"
    return "not significant"


def interval_verdict(ci) -> str:
    """The verdict an interval of "worse minus better" shifts gives: ``"holds"`` above zero,
    ``"reversed"`` below, ``"not significant"`` when it holds zero (``None`` ends are unbounded)."""
    lo, hi = ci
    if lo is not None and lo > 0:
        return "holds"
    if hi is not None and hi < 0:
        return "reversed"
    return "not significant"


def _finite(x) -> np.ndarray:
    x = np.asarray([v for v in x if v is not None], np.float64).ravel()
    return x[np.isfinite(x)]


@functools.lru_cache(maxsize=256)
def mann_whitney_null(m: int, n: int) -> np.ndarray:
    """``P(S = s)``, ``s = 0 .. m n``, of ``S = #{(i, j): a_i < b_j}`` for ``m`` and ``n`` exchangeable
    values without ties: the coefficients of the Gaussian binomial ``[m + n, m]_q = prod_k (1 -
    q^(n + k)) / (1 - q^k)``, ``k = 1 .. m``, over ``C(m + n, m)``. ``(m n + 1,)`` float64."""
    poly = np.zeros(m * n + 1, np.int64)
    poly[0] = 1
    for k in range(1, m + 1):
        poly[n + k:] -= poly[:m * n + 1 - n - k].copy()       # times (1 - q^(n + k))
        for i in range(k, m * n + 1):                         # over (1 - q^k): a running sum with stride k
            poly[i] += poly[i - k]
    return poly / math.comb(m + n, m)


@functools.lru_cache(maxsize=256)
def signed_rank_null(n: int) -> np.ndarray:
    """``P(T = t)``, ``t = 0 .. n (n + 1) / 2``, of the Wilcoxon signed-rank sum ``T`` of ``n`` pairs
    without ties or zeros: the coefficients of ``prod_k (1 + q^k)``, ``k = 1 .. n``, over ``2^n``."""
    poly = np.zeros(n * (n + 1) // 2 + 1, np.float64)
    poly[0] = 1.0
    for k in range(1, n + 1):
        poly[k:] = poly[k:] + poly[:-k].copy()
    return poly / 2.0 ** n


def _upper_tail(pmf: np.ndarray) -> np.ndarray:
    """``P(S >= s)`` for ``s = 0 .. len(pmf) - 1``."""
    return np.cumsum(pmf[::-1])[::-1]


def _rank_interval(values: np.ndarray, tail: np.ndarray, alpha: float) -> list:
    """``[c-th largest, c-th smallest]`` of ``values`` (the differences or Walsh averages), ``c`` the
    smallest count with ``P(S >= c) < alpha``: the lower end is above zero exactly when at least ``c``
    values are, i.e. when the one-sided test rejects. ``None`` ends where no count reaches ``alpha``
    (too few seeds to decide)."""
    below = np.flatnonzero(tail < alpha)
    if below.size == 0:
        return [None, None]
    c = int(below[0])
    v = np.sort(values)
    return [float(v[v.size - c]), float(v[c - 1])]


def _tail_p(tail: np.ndarray, s: float) -> float:
    """``P(S >= s)``; a count with a half from ties is rounded up (conservative)."""
    return float(tail[min(int(math.ceil(s)), tail.size - 1)]) if s <= tail.size - 1 else 0.0


def compare_independent(better, worse, *, alpha: float = ALPHA) -> dict | None:
    """The claim "``better`` has lower errors than ``worse``" on two independent samples ``(n_1,)``, ``(n_2,)``.

    Returns ``{"test": "Mann-Whitney U (one-sided)", "n": [n_1, n_2], "U", "p", "p_reverse", "effect":
    the Hodges-Lehmann shift of worse over better, "ci": [lo, hi], "ci_level", "prob_superiority",
    "verdict"}``; ``U`` is scipy's (``#{better > worse}`` + ties / 2), ``p = P(U <= U_obs)`` exactly;
    ``None`` when a sample has fewer than two finite values.
    """
    a, b = _finite(better), _finite(worse)
    if a.size < 2 or b.size < 2:
        return None
    d = (b[None, :] - a[:, None]).ravel()                  # worse_j - better_i, (n_1 n_2,)
    tail = _upper_tail(mann_whitney_null(a.size, b.size))
    s_for = np.sum(d > 0) + 0.5 * np.sum(d == 0)           # pairs in the claimed order
    p, p_rev = _tail_p(tail, s_for), _tail_p(tail, d.size - s_for)
    ci = _rank_interval(d, tail, alpha)
    return {"test": "Mann-Whitney U (one-sided)", "n": [int(a.size), int(b.size)], "U": float(d.size - s_for),
            "p": p, "p_reverse": p_rev, "effect": float(np.median(d)), "effect_name": "Hodges-Lehmann shift",
            "ci": ci, "ci_level": 1 - 2 * alpha, "prob_superiority": float(s_for / d.size),
            "verdict": interval_verdict(ci)}


def _paired_finite(better, worse) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray([np.nan if v is None else v for v in better], np.float64)
    b = np.asarray([np.nan if v is None else v for v in worse], np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired samples need the same length (got {a.size} and {b.size})")
    keep = np.isfinite(a) & np.isfinite(b)
    return a[keep], b[keep]


def walsh_averages(d) -> np.ndarray:
    """``(d_i + d_j) / 2`` for every ``i <= j``: ``(n (n + 1) / 2,)``."""
    d = np.asarray(d, np.float64)
    i, j = np.triu_indices(d.size)
    return 0.5 * (d[i] + d[j])


def compare_paired(better, worse, *, alpha: float = ALPHA) -> dict | None:
    """The claim "``better`` has lower errors than ``worse``" on paired samples ``(n,)`` (pair ``i`` shares seed ``i``).

    Returns ``{"test": "Wilcoxon signed-rank (one-sided)", "n", "W", "p", "p_reverse", "effect": the
    Hodges-Lehmann estimate of worse - better, "ci", "ci_level", "better_pairs", "verdict"}``; ``W``
    is scipy's (the rank sum of the pairs against the claim), ``p = P(T <= W)`` exactly; pairs that tie
    are dropped (as scipy's default does); ``None`` with fewer than two pairs left.
    """
    a, b = _paired_finite(better, worse)
    d = b - a                                              # worse - better, (n,)
    d = d[d != 0]
    if d.size < 2:
        return None
    walsh = walsh_averages(d)
    tail = _upper_tail(signed_rank_null(d.size))
    ranks = stats.rankdata(np.abs(d))
    t_for = float(ranks[d > 0].sum())
    p, p_rev = _tail_p(tail, t_for), _tail_p(tail, walsh.size - t_for)
    ci = _rank_interval(walsh, tail, alpha)
    return {"test": "Wilcoxon signed-rank (one-sided)", "n": int(d.size), "W": float(walsh.size - t_for), "p": p,
            "p_reverse": p_rev, "effect": float(np.median(walsh)), "effect_name": "Hodges-Lehmann shift",
            "ci": ci, "ci_level": 1 - 2 * alpha, "better_pairs": int(np.sum(d > 0)), "verdict": interval_verdict(ci)}


def _pitman_morgan(a: np.ndarray, b: np.ndarray, alternative: str) -> float:
    return float(stats.pearsonr(a + b, a - b, alternative=alternative).pvalue)


def _ratio_bound(a: np.ndarray, b: np.ndarray, alternative: str, alpha: float, start: float) -> float | None:
    """The variance ratio ``rho`` at which the Pitman-Morgan test of ``sqrt(rho) a`` against ``b``
    (``alternative``) stops rejecting at ``alpha``, by bisection in ``log rho`` from ``start``."""
    rejects = lambda log_rho: _pitman_morgan(math.exp(0.5 * log_rho) * a, b, alternative) < alpha
    lo, hi = math.log(start) - 30.0, math.log(start) + 30.0
    if alternative == "less":                  # rejects for small rho: the lower bound
        if not rejects(lo):
            return None
        inside, outside = hi, lo
    else:                                      # rejects for large rho: the upper bound
        if not rejects(hi):
            return None
        inside, outside = lo, hi
    for _ in range(80):
        mid = 0.5 * (inside + outside)
        inside, outside = (inside, mid) if rejects(mid) else (mid, outside)
    return math.exp(0.5 * (inside + outside))


def compare_paired_variance(better, worse, *, alpha: float = ALPHA) -> dict | None:
    """The claim "``better`` has a smaller variance than ``worse``" on paired samples ``(n,)``.

    Pitman-Morgan: ``corr(a + b, a - b) = (var a - var b) / sqrt(var(a + b) var(a - b))``, tested
    below zero with ``scipy.stats.pearsonr``. Returns ``{"test", "n", "r", "p", "p_reverse", "effect":
    var(worse) / var(better), "ci", "ci_level", "verdict"}``; ``None`` with fewer than three pairs.
    """
    a, b = _paired_finite(better, worse)
    if a.size < 3 or np.ptp(a + b) == 0 or np.ptp(a - b) == 0 or np.ptp(a) == 0:
        return None
    res = stats.pearsonr(a + b, a - b, alternative="less")
    p, p_rev = float(res.pvalue), _pitman_morgan(a, b, "greater")
    ratio = float(np.var(b, ddof=1) / np.var(a, ddof=1))
    ci = [_ratio_bound(a, b, "less", alpha, ratio), _ratio_bound(a, b, "greater", alpha, ratio)]
    return {"test": "Pitman-Morgan (Pearson, one-sided)", "n": int(a.size), "r": float(res.statistic), "p": p,
            "p_reverse": p_rev, "effect": ratio, "effect_name": "variance ratio", "ci": ci,
            "ci_level": 1 - 2 * alpha, "verdict": verdict(p, p_rev, alpha)}


def permutation_contrast(x, y, statistic, *, alternative: str = "greater", n_resamples: int = N_RESAMPLES,
                         seed: int = 0, paired: bool = False) -> dict:
    """Is ``statistic(x) - statistic(y)`` larger than chance? ``x (n_x, ...)`` and ``y (n_y, ...)`` are
    seed-level records of two groups (a seed's whole Table II, say); ``statistic(rows (..., n, ...))``
    returns the effect of a group's rows, batched over leading axes.

    A permutation test over the seeds' group labels (``scipy.stats.permutation_test``; every
    arrangement when there are at most ``n_resamples``). Independent groups (``paired=False``): the
    seeds are shuffled between the groups, and the p-value is uniform when all seeds are
    exchangeable. Paired (``paired=True``, ``x[i]`` and ``y[i]`` the same seed, e.g. the same
    initialisation in two regimes, ``n_x == n_y``): the labels are swapped within each seed (``2^n``
    arrangements), so what the seeds share cancels, and the p-value is uniform when the two records
    of each seed are exchangeable. Returns ``{"test", "n", "effect_x", "effect_y", "difference", "p",
    "alternative", "exact", "paired"}``.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"a permutation contrast needs two seeds in each group (got {len(x)} and {len(y)})")
    if paired and len(x) != len(y):
        raise ValueError(f"a paired permutation contrast needs the same seeds in both groups (got {len(x)} and {len(y)})")
    rows = np.concatenate([x, y])

    def diff(ix, iy, axis=-1):
        ix, iy = np.asarray(ix).astype(np.int64), np.asarray(iy).astype(np.int64)
        return statistic(rows[ix]) - statistic(rows[iy])

    res = stats.permutation_test((np.arange(len(x)), np.arange(len(x), len(rows))), diff,
                                 permutation_type="samples" if paired else "independent", alternative=alternative,
                                 vectorized=True, n_resamples=n_resamples, rng=np.random.default_rng(seed))
    exact = (2 ** len(x) if paired else math.comb(len(rows), len(x))) <= n_resamples
    return {"test": "paired permutation over seeds (labels swapped within each seed)" if paired
            else "permutation over seeds", "n": [int(len(x)), int(len(y))],
            "effect_x": float(statistic(x)), "effect_y": float(statistic(y)), "difference": float(res.statistic),
            "p": float(res.pvalue), "alternative": alternative, "exact": exact, "paired": bool(paired)}


def reading(result: dict | None) -> str:
    """One line for a claim's test: ``"holds (p = 0.004)"``, ``"not significant (p = 0.31)"``,
    ``"reversed (p = 0.01 the other way)"``, or ``"not tested"``."""
    if not result:
        return "not tested"
    if result["verdict"] == "reversed":
        return f"reversed ({p_text(result['p_reverse'])} the other way)"
    return f"{result['verdict']} ({p_text(result['p'])})"


P_FLOOR = 1e-18     # below it a p-value is float rounding and the tests' approximations, not a number to print


def p_text(p: float) -> str:
    """A p-value in words: ``"p = 0.0039"``, ``"p = 6.6e-04"``, or ``"p < 1e-18"`` below :data:`P_FLOOR`
    (where a combined or asymptotic p is no longer an exact number, and 0 would read as certainty)."""
    if p < P_FLOOR:
        return f"p < {P_FLOOR:.0e}"
    return f"p = {p:.2g}" if p >= 1e-3 else f"p = {p:.1e}"


def adjusted(pvalues) -> list[float | None]:
    """Benjamini-Hochberg adjusted p-values of a family of tests (``scipy.stats.false_discovery_control``),
    in the input's order; ``None`` stays ``None``."""
    idx = [i for i, p in enumerate(pvalues) if p is not None and math.isfinite(p)]
    out: list[float | None] = [None] * len(pvalues)
    if idx:
        for i, q in zip(idx, stats.false_discovery_control([pvalues[i] for i in idx], method="bh")):
            out[i] = float(q)
    return out
