"""The scale bench: its profile plan (the real set's count and spread of lengths) and the exponent
that benchmarks/bench_scale.py fits over the sizes."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from complexndm_core.data.bench import HELD_OUT_HOURS, REAL_SPREAD, _profile_plan

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench_scale():
    spec = importlib.util.spec_from_file_location("bench_scale", ROOT / "benchmarks" / "bench_scale.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("k", [0.0, 0.5, 1.0, 1.7])
def test_fit_exponent_recovers_a_power_law(bench_scale, k):
    hours = [20.0, 60.0, 185.0]
    assert bench_scale.fit_exponent(hours, [3.0 * h ** k for h in hours]) == pytest.approx(k, abs=1e-12)


def test_fit_exponent_of_noisy_values_is_the_least_squares_slope(bench_scale):
    hours, values = np.array([20.0, 60.0, 185.0]), np.array([2.0, 7.0, 19.0])
    x, y = np.log(hours), np.log(values)
    slope = np.sum((x - x.mean()) * (y - y.mean())) / np.sum((x - x.mean()) ** 2)
    assert bench_scale.fit_exponent(hours, values) == pytest.approx(slope, rel=1e-12)
    with pytest.raises(ValueError):
        bench_scale.fit_exponent([20.0, 20.0], [1.0, 2.0])


def test_the_real_sets_count_at_its_size(bench_scale):
    assert bench_scale.profiles_for(185.0) == 69
    assert bench_scale.profiles_for(60.0) == 22 and bench_scale.profiles_for(9.0) == 4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_fixed_profile_count_has_the_real_spread_and_the_hours(seed):
    plan = dict(_profile_plan(np.random.default_rng(seed), 185.0, profiles=69))
    assert len(plan) == 69 and sum(plan.values()) == pytest.approx(185.0)
    assert all(plan[pid] == h for pid, h in HELD_OUT_HOURS.items())
    sessions = np.array([h for pid, h in plan.items() if pid not in HELD_OUT_HOURS])
    assert sessions.max() / sessions.min() <= REAL_SPREAD
    # log-uniform over REAL_SPREAD to 1: the logs of the ratios to the longest fill [0, log spread],
    # the widest gap far below the whole range (66 draws)
    logs = np.sort(np.log(sessions / sessions.min()))
    assert logs[-1] > 0.8 * math.log(REAL_SPREAD) and np.max(np.diff(logs)) < 0.3 * math.log(REAL_SPREAD)


def test_a_profile_count_too_small_is_refused():
    with pytest.raises(ValueError, match="profiles must be >= 4"):
        _profile_plan(np.random.default_rng(0), 20.0, profiles=3)
