import warnings

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.stats import bootstrap_ci, mean_difference_ci, mean_std, rank, spearman


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def test_bootstrap_mean_ci_matches_scipy_percentile(rng):
    samples = rng.lognormal(size=60)
    ours = bootstrap_ci(samples, n_resamples=20_000, seed=1)
    reference = scipy.stats.bootstrap(
        (samples,), np.mean, n_resamples=20_000, method="percentile", confidence_level=0.95, random_state=2
    ).confidence_interval
    width = reference.high - reference.low
    assert ours.estimate == pytest.approx(samples.mean())
    assert ours.low == pytest.approx(reference.low, abs=0.05 * width)
    assert ours.high == pytest.approx(reference.high, abs=0.05 * width)


def test_mean_difference_ci_matches_scipy_two_sample(rng):
    first, second = rng.normal(1.0, 1.0, size=40), rng.normal(0.3, 2.0, size=25)
    ours = mean_difference_ci(first, second, confidence=0.9, n_resamples=20_000, seed=3)
    reference = scipy.stats.bootstrap(
        (first, second),
        lambda a, b, axis: a.mean(axis=axis) - b.mean(axis=axis),
        n_resamples=20_000,
        method="percentile",
        confidence_level=0.9,
        random_state=4,
    ).confidence_interval
    width = reference.high - reference.low
    assert ours.estimate == pytest.approx(first.mean() - second.mean())
    assert ours.low == pytest.approx(reference.low, abs=0.05 * width)
    assert ours.high == pytest.approx(reference.high, abs=0.05 * width)
    assert ours.confidence == 0.9


def test_bootstrap_is_seeded_and_covers_the_mean(rng):
    samples = rng.normal(size=30)
    assert bootstrap_ci(samples, seed=7) == bootstrap_ci(samples, seed=7)
    interval = bootstrap_ci(samples)
    assert interval.low < interval.estimate < interval.high


def test_ci_excludes_zero():
    assert mean_difference_ci(np.array([5.0, 5.1, 4.9, 5.2]), np.array([0.1, -0.1, 0.0, 0.05])).excludes_zero()
    assert not bootstrap_ci(np.array([-1.0, 1.0, -0.5, 0.5])).excludes_zero()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(samples=()), "at least one"),
        (dict(samples=(np.ones(1),)), "at least 2"),
        (dict(confidence=1.0), "confidence"),
    ],
)
def test_bootstrap_rejects_bad_input(kwargs, match):
    samples = kwargs.pop("samples", (np.ones(5),))
    with pytest.raises(ValueError, match=match):
        bootstrap_ci(*samples, **kwargs)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(-5, 5), min_size=2, max_size=30))
def test_rank_matches_scipy_with_ties(values):
    np.testing.assert_allclose(rank(np.array(values)), scipy.stats.rankdata(values))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(-4, 4), st.floats(-10, 10)), min_size=3, max_size=30))
def test_spearman_matches_scipy(pairs):
    x, y = np.array(pairs).T
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.stats.ConstantInputWarning)
        reference = scipy.stats.spearmanr(x, y).statistic
    ours = spearman(x, y)
    if np.isnan(reference):
        assert np.isnan(ours)
    else:
        assert ours == pytest.approx(reference, abs=1e-12)


def test_spearman_of_a_monotone_map_is_one(rng):
    x = rng.normal(size=20)
    assert spearman(x, np.exp(x)) == pytest.approx(1.0)
    assert spearman(x, -(x**3)) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="same length"):
        spearman(x, x[:-1])


def test_mean_std_matches_numpy(rng):
    curves = rng.normal(size=(7, 5))
    mean, std = mean_std(curves)
    np.testing.assert_allclose(mean, curves.mean(axis=0))
    np.testing.assert_allclose(std, np.std(curves, axis=0, ddof=1))
    np.testing.assert_array_equal(mean_std(curves[:1])[1], np.zeros(5))
