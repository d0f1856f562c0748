"""The baselines, the kept pairs and the fitness shapings on their own, against naive references."""

import statistics

import numpy as np
import pytest

from sb3_wp import WeightPerturbation
from sb3_wp.shaping import (
    BASELINES,
    FITNESS_SHAPINGS,
    centered_ranks,
    moving_average_baseline,
    no_baseline,
    no_shaping,
    perturbation_weights,
    std_shaping,
    top_pairs,
    value_baseline,
)


def naive_centered_ranks(values):
    ranks = [
        sum(other < value for other in values) + 0.5 * (sum(other == value for other in values) - 1) for value in values
    ]
    return [rank / (len(values) - 1) - 0.5 for rank in ranks]


def naive_top_pairs(returns, n_top):
    n_pairs = len(returns) // 2
    # Python's sort is stable, also with reverse=True: equal pairs keep their draw order.
    ranking = sorted(range(n_pairs), key=lambda pair: max(returns[pair], returns[n_pairs + pair]), reverse=True)
    chosen = sorted(ranking[:n_top])
    return chosen + [pair + n_pairs for pair in chosen]


def test_the_value_baseline_is_the_unperturbed_return_and_keeps_the_average():
    assert value_baseline(np.array([1.0, 5.0]), 2.5, 7.0, 0.9) == (2.5, 7.0)
    with pytest.raises(ValueError, match=r"the value baseline needs the return of the unperturbed weights \(value\)"):
        value_baseline(np.array([1.0, 5.0]), None, None, 0.9)


def test_no_baseline_is_zero_and_keeps_the_average():
    assert no_baseline(np.array([1.0, 5.0]), 2.5, 7.0, 0.9) == (0.0, 7.0)


def test_the_moving_average_is_the_exponential_average_of_past_means():
    rng = np.random.default_rng(0)
    batches = [rng.normal(size=5) for _ in range(6)]
    momentum = 0.7
    means = [statistics.fmean(batch) for batch in batches]
    average = None
    for t, batch in enumerate(batches):
        baseline, average = moving_average_baseline(batch, None, average, momentum)
        # Closed form: the first mean weighs momentum^t, every later mean k weighs (1 - momentum) momentum^(t - k).
        past = means[0] * momentum ** max(t - 1, 0) + sum(
            (1 - momentum) * momentum ** (t - 1 - k) * means[k] for k in range(1, t)
        )
        now = means[0] * momentum**t + sum((1 - momentum) * momentum ** (t - k) * means[k] for k in range(1, t + 1))
        assert baseline == pytest.approx(past, rel=1e-12)
        assert average == pytest.approx(now, rel=1e-12)


def test_every_pair_is_kept_without_n_top():
    np.testing.assert_array_equal(top_pairs(np.array([3.0, 1.0, 2.0]), None), [0, 1, 2])


@pytest.mark.parametrize("n_top", [1, 2, 3, 4, 5])
def test_top_pairs_are_the_naive_ranking(n_top):
    rng = np.random.default_rng(n_top)
    returns = rng.normal(size=10)
    np.testing.assert_array_equal(top_pairs(returns, n_top), naive_top_pairs(list(returns), n_top))


def test_tied_pairs_are_kept_in_draw_order():
    # Pairs 1, 2 and 3 tie at a best return of 4; the first two of them are kept.
    returns = np.array([0.0, 4.0, 1.0, 4.0, 9.0, 2.0, 4.0, 0.0])
    np.testing.assert_array_equal(top_pairs(returns, 2), [0, 1, 4, 5])
    np.testing.assert_array_equal(top_pairs(returns, 3), naive_top_pairs(list(returns), 3))


@pytest.mark.parametrize(
    ("returns", "n_top", "message"),
    [
        (np.arange(5.0), 1, r"n_top must be in \[1, 2\] for 5 antithetic returns, got 1"),
        (np.arange(6.0), 4, r"n_top must be in \[1, 3\] for 6 antithetic returns, got 4"),
        (np.arange(6.0), 0, r"n_top must be in \[1, 3\] for 6 antithetic returns, got 0"),
    ],
)
def test_top_pairs_refuse_what_is_not_a_set_of_pairs(returns, n_top, message):
    with pytest.raises(ValueError, match=message):
        top_pairs(returns, n_top)


def test_no_shaping_is_eq1():
    np.testing.assert_array_equal(no_shaping(np.array([1.0, 4.0, -2.0]), 1.5), [-0.5, 2.5, -3.5])


def test_std_shaping_divides_by_the_population_std():
    returns = [1.0, 4.0, -2.0, 7.5]
    spread = statistics.pstdev(returns)
    expected = [(r - 0.5) / spread for r in returns]
    np.testing.assert_allclose(std_shaping(np.array(returns), 0.5), expected, rtol=1e-14)


def test_std_shaping_of_equal_returns_is_zero():
    np.testing.assert_array_equal(std_shaping(np.full(4, 3.0), 1.0), np.zeros(4))


def test_centered_ranks_are_the_naive_ranks_with_ties_sharing():
    returns = [3.0, -1.0, 3.0, 10.0, 0.5, 3.0]
    np.testing.assert_allclose(centered_ranks(np.array(returns), 100.0), naive_centered_ranks(returns), rtol=1e-15)


def test_a_single_return_has_rank_weight_zero():
    np.testing.assert_array_equal(centered_ranks(np.array([5.0]), 0.0), [0.0])


@pytest.mark.parametrize("name", ["std", "centered_ranks"])
def test_scale_free_shapings_ignore_an_affine_change_of_the_returns(name):
    rng = np.random.default_rng(1)
    returns, baseline = rng.normal(size=7), 0.3
    shaping = FITNESS_SHAPINGS[name]
    np.testing.assert_allclose(shaping(8.0 * returns + 3.0, 8.0 * baseline + 3.0), shaping(returns, baseline))


@pytest.mark.parametrize("name", list(FITNESS_SHAPINGS))
def test_every_shaping_gives_one_weight_per_return_ordered_as_the_returns(name):
    returns = np.array([0.2, -1.0, 3.0, 1.5, 0.0])
    weights = FITNESS_SHAPINGS[name](returns, 0.1)
    assert weights.shape == returns.shape
    assert np.argsort(weights).tolist() == np.argsort(returns).tolist()


def test_perturbation_weights_keep_the_top_pairs_then_shape_their_returns():
    returns = np.array([0.0, 4.0, 1.0, 9.0, 2.0, -3.0])
    kept, weights = perturbation_weights(returns, 1.0, "std", 2)
    assert kept.tolist() == [0, 1, 3, 4]
    selected = [0.0, 4.0, 9.0, 2.0]
    np.testing.assert_allclose(weights, [(r - 1.0) / statistics.pstdev(selected) for r in selected], rtol=1e-14)
    with pytest.raises(ValueError, match=r"fitness_shaping must be one of \['none', 'std', 'centered_ranks'\]"):
        perturbation_weights(returns, 1.0, "rank", None)


@pytest.mark.parametrize(("argument", "table"), [("baseline", BASELINES), ("fitness_shaping", FITNESS_SHAPINGS)])
def test_the_tables_are_what_the_algorithm_accepts(argument, table):
    for name in table:
        assert getattr(WeightPerturbation("LinearPolicy", "Pendulum-v1", **{argument: name}), argument) == name
    with pytest.raises(ValueError, match=f"{argument} must be one of {list(table)}".replace("[", r"\[")):
        WeightPerturbation("LinearPolicy", "Pendulum-v1", **{argument: "unknown"})
