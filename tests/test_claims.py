"""complexndm_core.claims: each read-out against scipy.stats and a hand computation on fixed inputs."""
import math

import numpy as np
import pytest
from scipy import stats

from complexndm_core import claims

BETTER = [1.1, 1.3, 0.9, 1.6, 1.2]
WORSE = [2.0, 1.5, 2.4, 1.9, 3.1]


def test_independent_matches_scipy_and_a_count_of_pairs():
    r = claims.compare_independent(BETTER, WORSE)
    ref = stats.mannwhitneyu(BETTER, WORSE, alternative="less")
    assert r["U"] == ref.statistic and r["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert r["p_reverse"] == pytest.approx(stats.mannwhitneyu(BETTER, WORSE, alternative="greater").pvalue)
    # one pair is out of order (1.6 > 1.5): A = 24 / 25; exact p = P(U <= 1) = 2 / C(10, 5)
    pairs = [(a < b) + 0.5 * (a == b) for a in BETTER for b in WORSE]
    assert r["prob_superiority"] == pytest.approx(np.mean(pairs)) == pytest.approx(24 / 25)
    assert r["p"] == pytest.approx(2 / math.comb(10, 5))
    assert r["effect"] == pytest.approx(np.mean(WORSE) - np.mean(BETTER))
    boot = stats.bootstrap((np.asarray(BETTER), np.asarray(WORSE)), lambda a, b, axis: b.mean(axis) - a.mean(axis),
                           n_resamples=claims.N_RESAMPLES, method="percentile", rng=np.random.default_rng(0))
    np.testing.assert_allclose(r["ci95"], boot.confidence_interval, rtol=1e-12)
    assert r["ci95"][0] < r["effect"] < r["ci95"][1] and r["verdict"] == "holds" and r["n"] == [5, 5]


def test_independent_verdicts_hold_reverse_and_not_significant():
    assert claims.compare_independent(WORSE, BETTER)["verdict"] == "reversed"
    mixed = claims.compare_independent([1.0, 2.0, 3.0, 4.0, 5.0], [1.5, 2.5, 3.5, 4.5, 0.5])
    assert mixed["verdict"] == "not significant" and mixed["p"] > 0.05 and mixed["p_reverse"] > 0.05
    assert claims.compare_independent([1.0], WORSE) is None                       # too few to test
    assert claims.compare_independent([1.0, None, math.nan, 2.0], WORSE)["n"] == [2, 5]


def test_paired_matches_scipy_on_the_differences():
    a = np.array([1.00, 1.10, 0.95, 1.30, 1.05, 1.20, 0.90])
    b = np.array([1.08, 1.25, 0.99, 1.28, 1.19, 1.33, 1.01])
    r = claims.compare_paired(a, b)
    ref = stats.wilcoxon(a - b, alternative="less")
    assert r["W"] == ref.statistic and r["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert r["p_reverse"] == pytest.approx(stats.wilcoxon(a - b, alternative="greater").pvalue)
    # 6 of 7 pairs favour a; the one against (0.02) has the smallest rank: W+ = 1, exact p = 2 / 2^7
    assert r["better_pairs"] == 6 and r["W"] == 1.0 and r["p"] == pytest.approx(2 / 2 ** 7)
    assert r["effect"] == pytest.approx(np.mean(b - a)) and r["verdict"] == "holds"
    boot = stats.bootstrap((a, b), lambda x, y, axis: np.mean(y, axis) - np.mean(x, axis), paired=True,
                           n_resamples=claims.N_RESAMPLES, method="percentile", rng=np.random.default_rng(0))
    np.testing.assert_allclose(r["ci95"], boot.confidence_interval, rtol=1e-12)
    assert claims.compare_paired(b, a)["verdict"] == "reversed"
    assert claims.compare_paired([1.0, 2.0], [1.0, 2.0]) is None                 # every pair ties
    with pytest.raises(ValueError, match="same length"):
        claims.compare_paired([1.0, 2.0], [1.0])


def test_paired_variance_is_pitman_morgan():
    rng = np.random.default_rng(3)
    base = rng.normal(size=16)
    a = 1.0 + 0.05 * base + 0.02 * rng.normal(size=16)           # small spread
    b = 1.2 + 0.30 * base + 0.10 * rng.normal(size=16)           # large spread, correlated with a
    r = claims.compare_paired_variance(a, b)
    va, vb, cab = np.var(a, ddof=1), np.var(b, ddof=1), np.cov(a, b)[0, 1]
    by_hand = (va - vb) / math.sqrt((va + vb + 2 * cab) * (va + vb - 2 * cab))
    assert r["r"] == pytest.approx(by_hand, rel=1e-10)
    assert r["p"] == pytest.approx(stats.pearsonr(a + b, a - b, alternative="less").pvalue, rel=1e-10)
    assert r["effect"] == pytest.approx(vb / va) and r["verdict"] == "holds"
    assert r["ci95"][0] < r["effect"] < r["ci95"][1]
    assert claims.compare_paired_variance(b, a)["verdict"] == "reversed"
    assert claims.compare_paired_variance(a[:2], b[:2]) is None


def test_readings_and_adjustment():
    assert claims.reading({"verdict": "holds", "p": 0.0039, "p_reverse": 0.99}) == "holds (p = 0.0039)"
    assert claims.reading({"verdict": "not significant", "p": 0.31, "p_reverse": 0.7}) == "not significant (p = 0.31)"
    assert claims.reading({"verdict": "reversed", "p": 0.99, "p_reverse": 0.004}) == "reversed (p = 0.004 the other way)"
    assert claims.reading(None) == "not tested"
    ps = [0.01, None, 0.04, 0.03, 0.5]
    q = claims.adjusted(ps)
    ref = stats.false_discovery_control([0.01, 0.04, 0.03, 0.5], method="bh")
    assert q[1] is None
    np.testing.assert_allclose([q[0], q[2], q[3], q[4]], ref)
