"""complexndm_core.sweeps.claims: each read-out against scipy.stats and a hand computation on fixed inputs."""
import math

import numpy as np
import pytest
from scipy import stats

from complexndm_core.sweeps import claims

BETTER = [1.1, 1.3, 0.9, 1.6, 1.2]
WORSE = [2.0, 1.5, 2.4, 1.9, 3.1]


def test_independent_matches_scipy_and_a_count_of_pairs():
    r = claims.compare_independent(BETTER, WORSE)
    ref = stats.mannwhitneyu(BETTER, WORSE, alternative="less", method="exact")
    assert r["U"] == ref.statistic and r["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert r["p_reverse"] == pytest.approx(stats.mannwhitneyu(BETTER, WORSE, alternative="greater").pvalue)
    # one pair is out of order (1.6 > 1.5): A = 24 / 25; exact p = P(U <= 1) = 2 / C(10, 5)
    pairs = [(a < b) + 0.5 * (a == b) for a in BETTER for b in WORSE]
    assert r["prob_superiority"] == pytest.approx(np.mean(pairs)) == pytest.approx(24 / 25)
    assert r["p"] == pytest.approx(2 / math.comb(10, 5))
    diffs = np.sort([b - a for a in BETTER for b in WORSE])
    assert r["effect"] == pytest.approx(np.median(diffs))                   # Hodges-Lehmann
    # 5 against 5: P(S >= 21) = 5 / 252 < 0.05 <= P(S >= 20) = 7 / 252 (S: pairs in order), so the
    # interval runs from the 21st largest to the 21st smallest of the 25 differences
    assert r["ci"] == pytest.approx([diffs[25 - 21], diffs[21 - 1]]) and r["ci_level"] == pytest.approx(0.9)
    assert r["ci"][0] < r["effect"] < r["ci"][1] and r["verdict"] == "holds" and r["n"] == [5, 5]


def test_the_exact_null_distributions_by_enumeration():
    from itertools import combinations, product

    m, n = 3, 4
    counts = np.zeros(m * n + 1)
    for pos in combinations(range(m + n), m):              # positions of the a's among the ranks
        b_pos = [k for k in range(m + n) if k not in pos]
        counts[sum(i < j for i in pos for j in b_pos)] += 1
    np.testing.assert_allclose(claims.mann_whitney_null(m, n), counts / counts.sum(), rtol=1e-12)
    t = np.zeros(16)
    for signs in product((0, 1), repeat=5):
        t[sum(k + 1 for k, s in enumerate(signs) if s)] += 1
    np.testing.assert_allclose(claims.signed_rank_null(5), t / 32, rtol=1e-12)


def test_verdicts_agree_with_intervals_and_scipy_on_random_samples():
    """The verdict is the interval's, and the interval's is the p-value's: on 300 random draws (many
    near the threshold), ``holds`` exactly when p < 0.05 and exactly when the lower end is above 0."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        m, n = rng.integers(2, 9, 2)
        a, b = rng.normal(size=m), rng.normal(size=n) + 2 * rng.normal()
        r = claims.compare_independent(a, b)
        assert r["p"] == pytest.approx(stats.mannwhitneyu(a, b, alternative="less", method="exact").pvalue, abs=1e-12)
        lo, hi = r["ci"]
        assert (r["verdict"] == "holds") == (r["p"] < 0.05) == (lo is not None and lo > 0)
        assert (r["verdict"] == "reversed") == (r["p_reverse"] < 0.05) == (hi is not None and hi < 0)
        k = int(rng.integers(3, 12))
        a = rng.normal(size=k)
        b = a + 0.5 * rng.normal(size=k) + 0.5 * rng.normal()
        r = claims.compare_paired(a, b)
        assert r["p"] == pytest.approx(stats.wilcoxon(a - b, alternative="less").pvalue, abs=1e-12)
        lo, hi = r["ci"]
        assert (r["verdict"] == "holds") == (r["p"] < 0.05) == (lo is not None and lo > 0)
        assert (r["verdict"] == "reversed") == (r["p_reverse"] < 0.05) == (hi is not None and hi < 0)
        b = a * rng.uniform(0.2, 3.0) + 0.3 * rng.normal(size=k)
        r = claims.compare_paired_variance(a, b)
        lo, hi = r["ci"]
        assert (r["verdict"] == "holds") == (lo is not None and lo > 1)
        assert (r["verdict"] == "reversed") == (hi is not None and hi < 1)


def test_independent_verdicts_hold_reverse_and_not_significant():
    assert claims.compare_independent(WORSE, BETTER)["verdict"] == "reversed"
    mixed = claims.compare_independent([1.0, 2.0, 3.0, 4.0, 5.0], [1.5, 2.5, 3.5, 4.5, 0.5])
    assert mixed["verdict"] == "not significant" and mixed["p"] > 0.05 and mixed["p_reverse"] > 0.05
    assert claims.compare_independent([1.0], WORSE) is None                       # too few to test
    assert claims.compare_independent([1.0, None, math.nan, 2.0], WORSE)["n"] == [2, 5]
    # 2 against 2 can never reach 5 % (1 / 6 at best): no interval end, never "holds"
    r = claims.compare_independent([1.0, 1.1], [5.0, 6.0])
    assert r["ci"] == [None, None] and r["verdict"] == "not significant" and r["p"] == pytest.approx(1 / 6)


def test_paired_matches_scipy_on_the_differences():
    a = np.array([1.00, 1.10, 0.95, 1.30, 1.05, 1.20, 0.90])
    b = np.array([1.08, 1.25, 0.99, 1.28, 1.19, 1.33, 1.01])
    r = claims.compare_paired(a, b)
    ref = stats.wilcoxon(a - b, alternative="less")
    assert r["W"] == ref.statistic and r["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert r["p_reverse"] == pytest.approx(stats.wilcoxon(a - b, alternative="greater").pvalue)
    # 6 of 7 pairs favour a; the one against (0.02) has the smallest rank: W+ = 1, exact p = 2 / 2^7
    assert r["better_pairs"] == 6 and r["W"] == 1.0 and r["p"] == pytest.approx(2 / 2 ** 7)
    d = b - a
    walsh = [(d[i] + d[j]) / 2 for i in range(7) for j in range(i, 7)]
    assert r["effect"] == pytest.approx(np.median(walsh)) and r["verdict"] == "holds"
    assert r["ci"][0] > 0 and r["ci"][0] < r["effect"] < r["ci"][1]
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
    lo, hi = r["ci"]
    assert 1 < lo < r["effect"] < hi
    # at the interval's ends the test of sqrt(rho) a against b sits on the 5 % line
    for rho, alt in ((lo, "less"), (hi, "greater")):
        p = stats.pearsonr(math.sqrt(rho) * a + b, math.sqrt(rho) * a - b, alternative=alt).pvalue
        assert p == pytest.approx(0.05, abs=1e-6)
    assert claims.compare_paired_variance(b, a)["verdict"] == "reversed"
    assert claims.compare_paired_variance(a[:2], b[:2]) is None


def _ring_range(rows):
    """The effect of a group of seed records ``(..., n, cells)``: the largest minus the smallest cell mean."""
    means = rows.mean(axis=-2)
    return means.max(axis=-1) - means.min(axis=-1)


def test_permutation_contrast_is_uniform_without_an_effect_and_small_with_one():
    """200 simulated pairs of groups (6 seeds each, 4 cells) drawn from one distribution: the p-values
    are uniform (Kolmogorov-Smirnov, p > 0.01). A planted effect (cell spread 3x in one group) gives
    p < 0.01 in most draws."""
    rng = np.random.default_rng(1)
    cells = np.array([0.0, 0.3, 0.6, 0.9])
    ps = [claims.permutation_contrast(cells + rng.normal(size=(6, 4)), cells + rng.normal(size=(6, 4)),
                                      _ring_range, seed=i)["p"] for i in range(200)]
    assert stats.kstest(ps, "uniform").pvalue > 0.01
    planted = [claims.permutation_contrast(3 * cells + 0.3 * rng.normal(size=(6, 4)),
                                           cells + 0.3 * rng.normal(size=(6, 4)), _ring_range, seed=i)
               for i in range(20)]
    assert np.median([r["p"] for r in planted]) < 0.01
    r = planted[0]
    assert r["exact"] and r["n"] == [6, 6] and r["difference"] == pytest.approx(r["effect_x"] - r["effect_y"])
    with pytest.raises(ValueError, match="two seeds"):
        claims.permutation_contrast(np.zeros((1, 4)), np.zeros((3, 4)), _ring_range)


def test_paired_permutation_contrast_is_uniform_without_an_effect_and_small_with_one():
    """Paired seeds (8 each, 4 cells) share a large seed effect in both groups. Without a difference
    between the groups the p-values of 200 simulations are uniform (Kolmogorov-Smirnov, p > 0.01); a
    planted effect (cell spread 3x in one group) gives p < 0.01 in most draws. The shared seed effect
    cancels in the paired test, while the unpaired test on the same planted data often misses it."""
    rng = np.random.default_rng(2)
    cells = np.array([0.0, 0.3, 0.6, 0.9])

    def pair(spread_x, noise):
        shared = 3.0 * rng.normal(size=(8, 4))                     # what a seed's initialisation gives both
        return (spread_x * cells + shared + noise * rng.normal(size=(8, 4)),
                cells + shared + noise * rng.normal(size=(8, 4)))

    ps = [claims.permutation_contrast(*pair(1.0, 1.0), _ring_range, seed=i, paired=True)["p"] for i in range(200)]
    assert stats.kstest(ps, "uniform").pvalue > 0.01
    planted = [pair(3.0, 0.2) for _ in range(20)]
    paired = [claims.permutation_contrast(x, y, _ring_range, seed=i, paired=True) for i, (x, y) in enumerate(planted)]
    unpaired = [claims.permutation_contrast(x, y, _ring_range, seed=i)["p"] for i, (x, y) in enumerate(planted)]
    assert np.median([r["p"] for r in paired]) < 0.01 < np.median(unpaired)
    r = paired[0]
    assert r["exact"] and r["paired"] and r["n"] == [8, 8]
    assert r["difference"] == pytest.approx(r["effect_x"] - r["effect_y"])
    assert r["p"] >= 1 / 2 ** 8                                   # 256 arrangements, the observed one among them
    with pytest.raises(ValueError, match="same seeds"):
        claims.permutation_contrast(np.zeros((3, 4)), np.zeros((4, 4)), _ring_range, paired=True)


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
