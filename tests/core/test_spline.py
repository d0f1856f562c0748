import math
import re

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_wp import WeightPerturbation
from sb3_wp.policies import SplinePolicy, smoothed_square_wave
from sb3_wp.policies.spline import knot_map

OBS = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
ACT = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def naive_spline(knots: list[float], phase: float) -> float:
    """Periodic Catmull-Rom cubic Hermite spline through ``knots`` (one period), written out by hand."""
    n = len(knots)
    u = phase * n
    i = math.floor(u) % n
    s = u - math.floor(u)
    p0, p1, p2, p3 = knots[(i - 1) % n], knots[i], knots[(i + 1) % n], knots[(i + 2) % n]
    m1, m2 = (p2 - p0) / 2, (p3 - p1) / 2
    return (
        (2 * s**3 - 3 * s**2 + 1) * p1 + (s**3 - 2 * s**2 + s) * m1 + (-2 * s**3 + 3 * s**2) * p2 + (s**3 - s**2) * m2
    )


def paper_knots(free: list[float]) -> list[float]:
    """p1..p12 of the paper's mapping: p1 = p7 = 0, p(k+6) = -p(k)."""
    return [0.0, *free, 0.0, *[-x for x in free]]


def waveform(policy: SplinePolicy, params: np.ndarray, phases: np.ndarray) -> np.ndarray:
    params = th.as_tensor(np.asarray(params, dtype=np.float64)).reshape(1, -1).expand(len(phases), -1)
    return policy.waveform(th.as_tensor(phases, dtype=th.float64), params).numpy()


def make_policy(**kwargs) -> SplinePolicy:
    return SplinePolicy(OBS, ACT, **kwargs).double()


def test_paper_mapping_has_five_parameters():
    policy = make_policy()
    assert policy.n_params == 5
    assert SplinePolicy.open_loop is True
    assert make_policy(n_knots=25).n_params == 11
    assert make_policy(antisymmetric=False).n_params == 12


def test_passes_through_its_knots():
    free = [0.3, -0.7, 1.1, 0.2, -0.4]
    values = waveform(make_policy(), free, np.arange(13) / 12)
    knots = paper_knots(free)
    np.testing.assert_allclose(values, [*knots, knots[0]], atol=1e-12)


def test_matches_a_naive_hermite_spline_for_every_candidate_of_a_batch():
    policy = make_policy()
    rng = np.random.default_rng(0)
    params = rng.normal(size=(50, 5))
    phases = rng.uniform(0, 1, size=50)
    batched = policy.waveform(th.as_tensor(phases), th.as_tensor(params)).numpy()
    naive = [naive_spline(paper_knots(list(p)), phase) for p, phase in zip(params, phases, strict=True)]
    np.testing.assert_allclose(batched, naive, atol=1e-12)


def test_is_c1_and_periodic():
    policy = make_policy()
    free = [0.3, -0.7, 1.1, 0.2, -0.4]
    knots = paper_knots(free)
    eps = 1e-6
    for i in range(13):
        left, at, right = waveform(policy, free, np.array([(i / 12 - eps) % 1, i / 12 % 1, (i / 12 + eps) % 1]))
        assert abs(left - at) < 1e-5 and abs(right - at) < 1e-5
        # Both one-sided slopes equal the Catmull-Rom tangent (per unit phase: 12 intervals).
        tangent = (knots[(i + 1) % 12] - knots[(i - 1) % 12]) / 2 * 12
        assert (at - left) / eps == pytest.approx(tangent, abs=1e-3)
        assert (right - at) / eps == pytest.approx(tangent, abs=1e-3)
    phases = np.linspace(0, 1, 37)
    np.testing.assert_allclose(waveform(policy, free, phases), waveform(policy, free, (phases + 1) % 1), atol=1e-12)


def test_half_period_antisymmetry():
    policy = make_policy()
    free = np.random.default_rng(1).normal(size=5)
    phases = np.random.default_rng(2).uniform(0, 0.5, size=200)
    np.testing.assert_allclose(waveform(policy, free, phases + 0.5), -waveform(policy, free, phases), atol=1e-12)


def test_reproduces_a_sampled_sine_to_interpolation_accuracy():
    phases = np.linspace(0, 1, 2001)
    errors = []
    for n_knots in (13, 25):
        policy = make_policy(n_knots=n_knots)
        half = (n_knots - 1) // 2
        free = np.sin(2 * np.pi * np.arange(1, half) / (n_knots - 1))
        errors.append(np.abs(waveform(policy, free, phases) - np.sin(2 * np.pi * phases)).max())
    assert errors[0] < 0.01
    # Catmull-Rom is third-order accurate: halving the knot spacing divides the error by about 8.
    assert 6 < errors[0] / errors[1] < 10


def test_reads_the_phase_from_the_observation():
    policy = SplinePolicy(OBS, ACT, phase_indices=(2, 0))
    free = th.tensor([[0.3, -0.7, 1.1, 0.2, -0.4]])
    phase = 0.37
    obs = th.tensor([[math.cos(2 * math.pi * phase), 5.0, math.sin(2 * math.pi * phase)]])
    expected = naive_spline(paper_knots(free[0].tolist()), phase)
    assert policy.forward_batch(obs, free).item() == pytest.approx(expected, abs=1e-5)


def test_smoothed_square_wave_start():
    free = smoothed_square_wave()
    assert free == [0.9] * 5
    policy = make_policy(initial_parameters=free)
    values = waveform(policy, policy.flat_parameters().numpy(), np.linspace(0, 1, 1001))
    assert np.abs(values).max() <= 1.0
    assert values[100:400].min() > 0.85
    general = smoothed_square_wave(n_knots=9, antisymmetric=False, level=1.0)
    assert general == [0.0, 1.0, 1.0, 1.0, 0.0, -1.0, -1.0, -1.0]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_knots=12), "n_knots"),
        (dict(n_knots=3), "n_knots"),
        (dict(antisymmetric=False, n_knots=2), "n_knots"),
        (dict(phase_indices=(0, 3)), "phase_indices"),
        (dict(phase_indices=(0,)), "phase_indices"),
        (dict(initial_parameters=[0.1, 0.2]), "initial_parameters"),
        (dict(initial_parameters=[0.1, 0.2, float("nan"), 0.1, 0.1]), "initial_parameters"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SplinePolicy(OBS, ACT, **kwargs)


def test_needs_a_one_dimensional_box_action():
    with pytest.raises(ValueError, match="one-dimensional Box"):
        SplinePolicy(OBS, spaces.Box(-1, 1, shape=(2,)))


def test_is_a_wp_policy_alias():
    assert WeightPerturbation.policy_aliases["SplinePolicy"] is SplinePolicy


def test_save_and_load_keep_the_knots(tmp_path):
    model = WeightPerturbation(
        "SplinePolicy", "sb3_wp/FlappingPlate-v0", policy_kwargs=dict(initial_parameters=smoothed_square_wave()), seed=0
    )
    model.policy.set_flat_parameters(th.tensor([0.1, 0.2, 0.3, 0.4, 0.5]))
    model.save(tmp_path / "spline")
    loaded = WeightPerturbation.load(tmp_path / "spline")
    assert isinstance(loaded.policy, SplinePolicy)
    th.testing.assert_close(loaded.policy.flat_parameters(), th.tensor([0.1, 0.2, 0.3, 0.4, 0.5]))
    obs = np.array([0.5, math.sqrt(3) / 2, 0.0])
    assert loaded.predict(obs)[0] == pytest.approx(model.predict(obs)[0])


def phase_observations(phases, indices=(0, 1)):
    """Observations holding (sin 2πφ, cos 2πφ) at ``indices`` and junk elsewhere."""
    obs = np.full((len(phases), 3), 7.0)
    obs[:, indices[0]], obs[:, indices[1]] = np.sin(2 * np.pi * phases), np.cos(2 * np.pi * phases)
    return obs


def test_state_dict_holds_the_free_parameters_only():
    policy = make_policy()
    assert policy.normalize_observations is False
    assert set(policy.state_dict()) == {name for name, _ in policy.named_parameters()} == {"knots"}


def test_squash_output_tanh_rescales_the_waveform_into_the_bounds():
    action_space = spaces.Box(-0.5, 2.0, shape=(1,), dtype=np.float32)
    free = [0.3, -1.7, 2.1, 0.2, -0.4]
    phases = np.linspace(0, 1, 25, endpoint=False)
    spline = np.array([naive_spline(paper_knots(free), phase) for phase in phases])
    params = th.tensor([free], dtype=th.float64).expand(len(phases), -1)
    squashed = SplinePolicy(OBS, action_space, squash_output=True)
    expected = -0.5 + (np.tanh(spline) + 1.0) / 2.0 * 2.5
    np.testing.assert_allclose(squashed.batched_actions(phase_observations(phases), params)[:, 0], expected, atol=1e-6)
    clipped = SplinePolicy(OBS, action_space)
    assert clipped.squash_output is False
    actions = clipped.batched_actions(phase_observations(phases), params)[:, 0]
    np.testing.assert_allclose(actions, np.clip(spline, -0.5, 2.0), atol=1e-6)


def test_phase_covers_the_whole_period():
    phases = np.array([0.0, 0.1, 0.3, 0.49, 0.51, 0.75, 0.8, 0.999])
    policy = make_policy(phase_indices=(2, 1))
    np.testing.assert_allclose(policy.phase(th.as_tensor(phase_observations(phases, (2, 1)))), phases, atol=1e-12)


def test_float32_observations_are_read_at_the_parameters_precision():
    rng = np.random.default_rng(3)
    free = rng.normal(size=5)
    obs = phase_observations(rng.uniform(0, 1, size=50)).astype(np.float32)
    # The phase the float32 features encode, worked out in float64.
    phases = np.arctan2(obs[:, 0].astype(np.float64), obs[:, 1].astype(np.float64)) / (2 * np.pi) % 1.0
    expected = [naive_spline(paper_knots(list(free)), phase) for phase in phases]
    params = th.as_tensor(free).reshape(1, -1).expand(50, -1)
    outputs = make_policy().forward_batch(th.from_numpy(obs), params)[:, 0].numpy()
    np.testing.assert_allclose(outputs, expected, atol=1e-12)


@pytest.mark.parametrize(
    ("n_knots", "antisymmetric", "knots_of"),
    [
        (5, True, lambda p: [0.0, p[0], 0.0, -p[0]]),
        (9, True, lambda p: [0.0, *p, 0.0, *[-x for x in p]]),
        (3, False, list),
        (8, False, list),
    ],
)
def test_the_smallest_knot_counts_and_those_off_the_default_match_the_naive_spline(n_knots, antisymmetric, knots_of):
    index, _ = knot_map(n_knots, antisymmetric)
    n_free = int(index.max()) + 1
    assert n_free == ((n_knots - 3) // 2 if antisymmetric else n_knots - 1)
    policy = make_policy(n_knots=n_knots, antisymmetric=antisymmetric)
    assert policy.n_params == n_free
    rng = np.random.default_rng(n_knots)
    params, phases = rng.normal(size=(40, n_free)), rng.uniform(0, 1, size=40)
    outputs = policy.waveform(th.as_tensor(phases), th.as_tensor(params)).numpy()
    naive = [naive_spline(knots_of(list(p)), phase) for p, phase in zip(params, phases, strict=True)]
    np.testing.assert_allclose(outputs, naive, atol=1e-12)


@pytest.mark.parametrize(
    ("n_knots", "antisymmetric", "message"),
    [
        (13.0, True, "n_knots must be an integer, got 13.0"),
        (True, False, "n_knots must be an integer, got True"),
        (3, True, "n_knots must be odd and >= 5 with antisymmetric=True, got 3"),
        (12, True, "n_knots must be odd and >= 5 with antisymmetric=True, got 12"),
        (2, False, "n_knots must be >= 3, got 2"),
    ],
)
def test_knot_map_refuses_bad_knot_counts_with_a_message(n_knots, antisymmetric, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        knot_map(n_knots, antisymmetric)


def test_initial_parameters_of_any_shape_are_flattened():
    policy = SplinePolicy(OBS, ACT, initial_parameters=np.array([[0.1], [0.2], [0.3], [0.4], [0.5]]))
    np.testing.assert_array_equal(policy.flat_parameters(), np.float32([0.1, 0.2, 0.3, 0.4, 0.5]))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_knots=9, antisymmetric=False, phase_indices=(2, 0), squash_output=True),
        dict(n_knots=7, antisymmetric=True, phase_indices=(1, 2), squash_output=True),
    ],
)
def test_rebuilt_from_its_constructor_parameters_it_acts_identically(kwargs):
    action_space = spaces.Box(-0.5, 2.0, shape=(1,), dtype=np.float32)
    policy = SplinePolicy(OBS, action_space, **kwargs)
    rebuilt = SplinePolicy(**policy._get_constructor_parameters())
    for name, value in kwargs.items():
        assert getattr(rebuilt, name) == value, name
    assert rebuilt.n_params == policy.n_params
    rng = np.random.default_rng(4)
    params = th.as_tensor(rng.normal(size=(30, policy.n_params)))
    obs = phase_observations(rng.uniform(0, 1, size=30), kwargs["phase_indices"])
    np.testing.assert_array_equal(rebuilt.batched_actions(obs, params), policy.batched_actions(obs, params))
    assert make_policy().antisymmetric is True
