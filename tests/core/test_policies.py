import itertools
import re

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.running_mean_std import RunningMeanStd

from sb3_wp.policies import LinearPolicy, MlpPolicy, PerturbablePolicy

OBS = spaces.Box(-5.0, 5.0, shape=(3,), dtype=np.float32)
BOX = spaces.Box(np.array([-1.0, -2.0]), np.array([1.0, 0.5]), dtype=np.float32)
DISCRETE = spaces.Discrete(4)


def naive_linear(obs, params, n_out, bias):
    """Reference: unpack W (and b) by hand for each candidate."""
    outputs = []
    for o, p in zip(obs, params):
        weight = p[: n_out * len(o)].reshape(n_out, len(o))
        out = weight @ o
        if bias:
            out = out + p[n_out * len(o) :]
        outputs.append(out)
    return np.array(outputs)


def naive_mlp(obs, params, sizes, activation=np.tanh):
    outputs = []
    for o, p in zip(obs, params):
        hidden, offset = o, 0
        for layer, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
            weight = p[offset : offset + n_in * n_out].reshape(n_out, n_in)
            offset += n_in * n_out
            bias = p[offset : offset + n_out]
            offset += n_out
            hidden = weight @ hidden + bias
            if layer < len(sizes) - 2:
                hidden = activation(hidden)
        outputs.append(hidden)
    return np.array(outputs)


@settings(max_examples=25, deadline=None)
@given(k=st.integers(1, 9), bias=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_linear_forward_batch_matches_naive(k, bias, seed):
    policy = LinearPolicy(OBS, BOX, bias=bias)
    generator = np.random.default_rng(seed)
    obs = generator.normal(size=(k, 3))
    params = generator.normal(size=(k, policy.n_params))
    out = policy.forward_batch(th.as_tensor(obs, dtype=th.float32), th.as_tensor(params, dtype=th.float32))
    np.testing.assert_allclose(out.detach().numpy(), naive_linear(obs, params, 2, bias), rtol=1e-4, atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(k=st.integers(1, 9), seed=st.integers(0, 2**31 - 1))
def test_mlp_forward_batch_matches_naive(k, seed):
    policy = MlpPolicy(OBS, BOX, net_arch=[5, 4])
    generator = np.random.default_rng(seed)
    obs = generator.normal(size=(k, 3))
    params = generator.normal(size=(k, policy.n_params))
    out = policy.forward_batch(th.as_tensor(obs, dtype=th.float32), th.as_tensor(params, dtype=th.float32))
    np.testing.assert_allclose(out.detach().numpy(), naive_mlp(obs, params, [3, 5, 4, 2]), rtol=1e-4, atol=1e-4)


def test_linear_without_bias_parameter_vector_is_the_weight_matrix():
    policy = LinearPolicy(spaces.Box(0.0, 1.0, (1,)), spaces.Box(-10, 10, (4,)))
    assert policy.n_params == 4
    assert np.all(policy.parameters_to_vector() == 0)
    w = np.array([0.5, -1.0, 2.0, 3.0])
    policy.load_from_vector(w)
    action, _ = policy.predict(np.ones(1, dtype=np.float32))
    np.testing.assert_allclose(action, w)


@pytest.mark.parametrize("policy_class", [LinearPolicy, MlpPolicy])
@pytest.mark.parametrize("squash_output", [False, True])
def test_batched_actions_equal_predict_per_candidate(policy_class, squash_output):
    policy = policy_class(OBS, BOX, squash_output=squash_output)
    generator = th.Generator().manual_seed(0)
    params = 3 * th.randn(6, policy.n_params, generator=generator)
    obs = np.random.default_rng(0).uniform(-5, 5, size=(6, 3)).astype(np.float32)
    batched = policy.batched_actions(obs, params)
    for index in range(6):
        policy.set_flat_parameters(params[index])
        np.testing.assert_allclose(batched[index], policy.predict(obs[index])[0], rtol=1e-5, atol=1e-6)
    assert np.all(batched >= BOX.low - 1e-6) and np.all(batched <= BOX.high + 1e-6)


@pytest.mark.parametrize("policy_class", [LinearPolicy, MlpPolicy])
def test_squashed_actions_are_tanh_rescaled_to_the_bounds(policy_class):
    policy = policy_class(OBS, BOX, squash_output=True)
    params = 0.7 * th.randn(6, policy.n_params, generator=th.Generator().manual_seed(2), dtype=th.float64)
    obs = np.random.default_rng(2).uniform(-2, 2, size=(6, 3))
    if policy_class is LinearPolicy:
        outputs = naive_linear(obs, params.numpy(), 2, bias=False)
    else:
        outputs = naive_mlp(obs, params.numpy(), [3, 64, 64, 2])
    # Outputs inside (-1, 1) and beyond it, where tanh and a clip into the bounds disagree.
    assert np.any(np.abs(outputs) < 0.9) and np.any(np.abs(outputs) > 1.1)
    expected = BOX.low + (np.tanh(outputs) + 1.0) / 2.0 * (BOX.high - BOX.low)
    batched = policy.batched_actions(obs.astype(np.float32), params.float())
    np.testing.assert_allclose(batched, expected, rtol=1e-5, atol=1e-5)
    policy.set_flat_parameters(params[0])
    np.testing.assert_allclose(policy.predict(obs[0].astype(np.float32))[0], expected[0], rtol=1e-5, atol=1e-5)


def test_box_actions_are_clipped_to_bounds():
    policy = LinearPolicy(OBS, BOX)
    policy.set_flat_parameters(th.full((policy.n_params,), 100.0))
    actions = policy.batched_actions(np.ones((2, 3), dtype=np.float32), policy.flat_parameters().expand(2, -1))
    np.testing.assert_array_equal(actions, np.stack([BOX.high, BOX.high]))


def test_discrete_actions_are_argmax():
    policy = MlpPolicy(OBS, DISCRETE, net_arch=[4])
    params = th.randn(5, policy.n_params, generator=th.Generator().manual_seed(1))
    obs = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    expected = naive_mlp(obs.astype(np.float64), params.double().numpy(), [3, 4, 4]).argmax(axis=1)
    np.testing.assert_array_equal(policy.batched_actions(obs, params), expected)


def test_flat_parameters_round_trip_and_shape_check():
    policy = MlpPolicy(OBS, BOX, net_arch=[3])
    vector = th.arange(policy.n_params, dtype=th.float32)
    policy.set_flat_parameters(vector)
    np.testing.assert_array_equal(policy.flat_parameters(), vector)
    np.testing.assert_array_equal(policy.parameters_to_vector(), vector.numpy())
    with pytest.raises(ValueError, match="parameter vector must have shape"):
        policy.set_flat_parameters(th.zeros(policy.n_params + 1))


def test_bad_policy_arguments():
    with pytest.raises(ValueError, match="net_arch must be a list of positive integers"):
        MlpPolicy(OBS, BOX, net_arch=[0])
    with pytest.raises(ValueError, match="squash_output=True needs a Box"):
        LinearPolicy(OBS, DISCRETE, squash_output=True)
    with pytest.raises(ValueError, match="finite action bounds"):
        LinearPolicy(OBS, spaces.Box(-np.inf, np.inf, (2,)), squash_output=True)


def test_linear_initial_weight_sets_every_weight_and_round_trips(tmp_path):
    policy = LinearPolicy(OBS, BOX, bias=True, initial_weight=1.5)
    weight, bias = policy.unflatten(policy.flat_parameters()[None])
    assert th.all(weight == 1.5) and th.all(bias == 0)
    policy.save(tmp_path / "policy.pth")
    assert LinearPolicy.load(tmp_path / "policy.pth").initial_weight == 1.5
    with pytest.raises(ValueError, match="initial_weight must be a finite number"):
        LinearPolicy(OBS, BOX, initial_weight=float("nan"))


def torch_actions(policy, obs, params):
    """The torch path of ``batched_actions``: ``forward_batch``, then what ``predict`` does to the outputs."""
    with th.inference_mode():
        obs_tensor = th.from_numpy(np.asarray(obs, dtype=np.float32)).to(params.dtype).reshape(len(obs), -1)
        actions = policy.outputs_to_actions(policy.forward_batch(obs_tensor, params)).numpy()
    if isinstance(policy.action_space, spaces.Discrete):
        return actions
    return np.clip(actions, policy.action_space.low, policy.action_space.high)


@pytest.mark.parametrize("dtype", [th.float32, th.float64])
@pytest.mark.parametrize(
    ("obs_dim", "action_space", "bias"), [(3, BOX, False), (3, BOX, True), (17, BOX, True), (40, DISCRETE, True)]
)
def test_linear_numpy_forward_equals_torch_bit_for_bit(obs_dim, action_space, bias, dtype):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
    policy = LinearPolicy(observation_space, action_space, bias=bias).to(dtype)
    generator = th.Generator().manual_seed(obs_dim)
    params = 3 * th.randn(500, policy.n_params, generator=generator, dtype=dtype)
    obs = np.random.default_rng(0).normal(scale=4.0, size=(500, obs_dim))
    with th.inference_mode():
        expected = policy.forward_batch(th.from_numpy(obs.astype(np.float32)).to(dtype), params).numpy()
    outputs = policy.forward_batch_numpy(obs.astype(np.float32), params.numpy())
    # Bit patterns, signed zeros included.
    np.testing.assert_array_equal(np.signbit(outputs), np.signbit(expected))
    np.testing.assert_array_equal(outputs, expected)
    np.testing.assert_array_equal(policy.batched_actions(obs, params), torch_actions(policy, obs, params))


@pytest.mark.parametrize(
    ("policy_class", "action_space", "squash"),
    [(LinearPolicy, BOX, False), (LinearPolicy, BOX, True), (MlpPolicy, BOX, False), (MlpPolicy, DISCRETE, False)],
)
def test_batched_actions_take_parameters_as_a_numpy_array(policy_class, action_space, squash):
    # The evaluator hands over a numpy view of its parameter tensor: the actions must be those of the tensor,
    # on the numpy forward (linear), the torch one (MLP) and the squashed torch path alike.
    policy = policy_class(OBS, action_space, squash_output=squash)
    params = 2 * th.randn(6, policy.n_params, generator=th.Generator().manual_seed(3))
    obs = np.random.default_rng(3).normal(scale=3.0, size=(6, 3)).astype(np.float32)
    expected = torch_actions(policy, obs, params)
    if squash:
        expected = policy.unscale_action(np.tanh(naive_linear(obs, params.numpy(), 2, False)).astype(np.float32))
    np.testing.assert_allclose(policy.batched_actions(obs, params.numpy()), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(policy.batched_actions(obs, params.numpy()), policy.batched_actions(obs, params))


class BiasOnlyPolicy(PerturbablePolicy):
    """The smallest subclass: outputs its parameters, and leaves every optional argument to the base class."""

    def __init__(self, observation_space, action_space):
        super().__init__(observation_space, action_space)
        self.bias = th.nn.Parameter(th.zeros(self.output_dim))

    def forward_batch(self, obs, params):
        return params


def test_by_default_actions_are_clipped_and_observations_not_normalised():
    policy = BiasOnlyPolicy(OBS, BOX)
    assert policy.squash_output is False and policy.normalize_observations is False
    assert set(policy.state_dict()) == {"bias"}
    # Clipped into the bounds, not squashed: 3 and -3 land on high[0] and low[1] exactly.
    np.testing.assert_array_equal(policy.batched_actions(np.zeros((1, 3)), th.tensor([[3.0, -3.0]])), [[1.0, -2.0]])
    for policy in (LinearPolicy(OBS, BOX), MlpPolicy(OBS, BOX)):
        assert policy.squash_output is False and policy.normalize_observations is False


@pytest.mark.parametrize(
    ("policy_class", "observation_space", "action_space", "kwargs", "message"),
    [
        (
            LinearPolicy,
            DISCRETE,
            BOX,
            {},
            "LinearPolicy needs a gymnasium.spaces.Box observation_space, got Discrete(4)",
        ),
        (MlpPolicy, DISCRETE, BOX, {}, "MlpPolicy needs a gymnasium.spaces.Box observation_space, got Discrete(4)"),
        (
            LinearPolicy,
            OBS,
            spaces.MultiBinary(2),
            {},
            "LinearPolicy serves gymnasium.spaces.Box or Discrete action spaces, got MultiBinary(2)",
        ),
        (LinearPolicy, OBS, DISCRETE, dict(squash_output=True), "squash_output=True needs a Box action_space"),
        # One bound infinite suffices: both must be finite.
        (
            LinearPolicy,
            OBS,
            spaces.Box(np.array([-1.0, -1.0]), np.array([1.0, np.inf])),
            dict(squash_output=True),
            "squash_output=True needs finite action bounds",
        ),
        (
            MlpPolicy,
            OBS,
            spaces.Box(np.array([-np.inf, -1.0]), np.array([1.0, 1.0])),
            dict(squash_output=True),
            "squash_output=True needs finite action bounds",
        ),
        (LinearPolicy, OBS, BOX, dict(normalize_observations="no"), "normalize_observations must be a bool, got 'no'"),
        (LinearPolicy, OBS, BOX, dict(initial_weight=True), "initial_weight must be a finite number, got True"),
        (LinearPolicy, OBS, BOX, dict(initial_weight="1.0"), "initial_weight must be a finite number, got '1.0'"),
    ],
)
def test_bad_arguments_are_refused_with_a_message(policy_class, observation_space, action_space, kwargs, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        policy_class(observation_space, action_space, **kwargs)


def test_a_hidden_layer_of_one_unit_is_allowed():
    policy = MlpPolicy(OBS, BOX, net_arch=[1])
    params = th.randn(4, policy.n_params, generator=th.Generator().manual_seed(4), dtype=th.float64)
    obs = np.random.default_rng(4).normal(size=(4, 3))
    out = policy.double().forward_batch(th.as_tensor(obs), params).numpy()
    np.testing.assert_allclose(out, naive_mlp(obs, params.numpy(), [3, 1, 2]), atol=1e-12)


@pytest.mark.parametrize("policy_class", [LinearPolicy, MlpPolicy])
def test_state_dict_is_the_parameters_and_the_float64_observation_statistics(policy_class):
    policy = policy_class(OBS, BOX, normalize_observations=True)
    statistics = {"observation_mean": ((3,), 0.0), "observation_var": ((3,), 1.0), "observation_count": ((), 1e-4)}
    state = policy.state_dict()
    assert set(state) == {name for name, _ in policy.named_parameters()} | set(statistics)
    # float64 (they accumulate over a whole run), starting at the identity with SB3's tiny prior count.
    for name, (shape, value) in statistics.items():
        assert state[name].dtype == th.float64 and state[name].shape == shape
        assert th.all(state[name] == value)


def test_statistics_of_a_multidimensional_observation_apply_to_its_flattened_coordinates():
    space = spaces.Box(-5.0, 5.0, shape=(2, 3), dtype=np.float32)
    policy = LinearPolicy(space, BOX, normalize_observations=True)
    rng = np.random.default_rng(5)
    statistics = RunningMeanStd(shape=(2, 3))
    statistics.mean, statistics.var, statistics.count = rng.normal(size=(2, 3)), rng.uniform(0.5, 2, (2, 3)), 7.0
    policy.set_observation_statistics(statistics)
    weight = 0.3 * rng.normal(size=(2, 6))
    policy.set_flat_parameters(th.as_tensor(weight.reshape(-1), dtype=th.float32))
    obs = rng.uniform(-2, 2, size=(4, 2, 3)).astype(np.float32)
    normalised = (obs.reshape(4, 6) - statistics.mean.reshape(-1)) / np.sqrt(statistics.var.reshape(-1) + 1e-8)
    expected = np.clip(normalised @ weight.T, BOX.low, BOX.high)
    np.testing.assert_allclose(policy.predict(obs)[0], expected, rtol=1e-5, atol=1e-5)
    params = th.as_tensor(np.tile(weight.reshape(1, -1), (4, 1)), dtype=th.float32)
    np.testing.assert_allclose(policy.batched_actions(obs, params), expected, rtol=1e-5, atol=1e-5)


def test_set_flat_parameters_casts_the_vector_to_the_policy_dtype():
    policy = MlpPolicy(OBS, BOX, net_arch=[3])
    vector = th.linspace(-1, 1, policy.n_params, dtype=th.float64)
    policy.set_flat_parameters(vector)
    assert all(parameter.dtype == th.float32 for parameter in policy.parameters())
    np.testing.assert_array_equal(policy.flat_parameters().numpy(), vector.numpy().astype(np.float32))


@pytest.mark.parametrize(("policy_dtype", "obs_dtype"), [(th.float64, th.float32), (th.float32, th.float64)])
def test_forward_casts_the_observations_to_the_policy_dtype(policy_dtype, obs_dtype):
    policy = LinearPolicy(OBS, BOX, bias=True).to(policy_dtype)
    params = th.randn(policy.n_params, generator=th.Generator().manual_seed(6), dtype=th.float64)
    policy.set_flat_parameters(params)
    obs = th.as_tensor(np.random.default_rng(6).normal(size=(5, 3)), dtype=obs_dtype)
    outputs = policy(obs)
    assert outputs.dtype == policy_dtype
    reference_params = params.to(policy_dtype).double().numpy()[None].repeat(5, axis=0)
    expected = naive_linear(obs.to(policy_dtype).double().numpy(), reference_params, 2, bias=True)
    np.testing.assert_allclose(outputs.detach().double().numpy(), expected, rtol=1e-5, atol=1e-6)


def test_squashed_actions_under_float64_parameters():
    # The squashed path runs the torch forward at the parameters' dtype, observations included.
    policy = LinearPolicy(OBS, BOX, bias=True, squash_output=True)
    params = 0.7 * th.randn(6, policy.n_params, generator=th.Generator().manual_seed(7), dtype=th.float64)
    obs = np.random.default_rng(7).uniform(-2, 2, size=(6, 3)).astype(np.float32)
    outputs = naive_linear(obs.astype(np.float64), params.numpy(), 2, bias=True)
    expected = BOX.low + (np.tanh(outputs) + 1.0) / 2.0 * (BOX.high - BOX.low)
    np.testing.assert_allclose(policy.batched_actions(obs, params), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(policy.batched_actions(obs, params.numpy()), expected, rtol=1e-6, atol=1e-6)


def test_batched_actions_take_the_numpy_forward_on_cpu_unless_squashing(monkeypatch):
    # The numpy forward spares torch's per-call overhead; squashed actions need torch's tanh.
    def refuse(*args):
        raise AssertionError("this forward should not run")

    obs = np.random.default_rng(8).normal(size=(5, 3)).astype(np.float32)
    params = th.randn(5, 8, generator=th.Generator().manual_seed(8))
    outputs = naive_linear(obs.astype(np.float64), params.double().numpy(), 2, bias=True)
    clipped = LinearPolicy(OBS, BOX, bias=True)
    monkeypatch.setattr(clipped, "forward_batch", refuse)
    for candidates in (params, params.numpy()):
        np.testing.assert_allclose(
            clipped.batched_actions(obs, candidates), np.clip(outputs, BOX.low, BOX.high), rtol=1e-5, atol=1e-6
        )
    squashed = LinearPolicy(OBS, BOX, bias=True, squash_output=True)
    monkeypatch.setattr(squashed, "forward_batch_numpy", refuse)
    expected = BOX.low + (np.tanh(outputs) + 1.0) / 2.0 * (BOX.high - BOX.low)
    for candidates in (params, params.numpy()):
        np.testing.assert_allclose(squashed.batched_actions(obs, candidates), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("policy_class", "kwargs"),
    [
        (LinearPolicy, dict(bias=True, squash_output=True, initial_weight=0.25, normalize_observations=True)),
        (MlpPolicy, dict(net_arch=[5, 3], activation_fn=th.nn.ReLU, squash_output=True, normalize_observations=True)),
    ],
)
def test_rebuilt_from_its_constructor_parameters_a_policy_acts_identically(policy_class, kwargs):
    policy = policy_class(OBS, BOX, **kwargs)
    statistics = RunningMeanStd(shape=(3,))
    statistics.mean, statistics.var, statistics.count = np.array([0.5, -1.0, 2.0]), np.array([4.0, 0.25, 1.0]), 9.0
    policy.set_observation_statistics(statistics)
    policy.set_flat_parameters(th.randn(policy.n_params, generator=th.Generator().manual_seed(9)))
    rebuilt = policy_class(**policy._get_constructor_parameters())
    for name, value in kwargs.items():
        assert getattr(rebuilt, name) == value, name
    rebuilt.load_state_dict(policy.state_dict())
    obs = np.random.default_rng(9).uniform(-5, 5, size=(16, 3)).astype(np.float32)
    np.testing.assert_array_equal(rebuilt.predict(obs)[0], policy.predict(obs)[0])


def test_a_coordinate_that_never_varied_is_normalised_finitely():
    # Observation coordinates that stay constant (zero variance) are common: they divide by sqrt(1e-8), not by 0.
    space = spaces.Box(-10.0, 10.0, shape=(2,))
    policy = LinearPolicy(space, spaces.Box(-100.0, 100.0, shape=(1,)), normalize_observations=True)
    statistics = RunningMeanStd(shape=(2,))
    statistics.mean, statistics.var, statistics.count = np.array([1.0, 3.0]), np.array([4.0, 0.0]), 10.0
    policy.set_observation_statistics(statistics)
    obs = np.array([[2.0, 3.0 + 2e-4]], dtype=np.float32)
    expected = (obs - np.float32([1.0, 3.0])) / np.sqrt(np.float32([4.0, 0.0]) + np.float32(1e-8))
    normalised = policy._normalize(th.as_tensor(obs)).numpy()
    assert np.all(np.isfinite(normalised))
    np.testing.assert_allclose(normalised, expected, rtol=1e-5)
    np.testing.assert_allclose(policy._normalize_array(obs), expected, rtol=1e-5)


@pytest.mark.parametrize("method", ["observation_statistics", "set_observation_statistics"])
def test_statistics_of_a_policy_built_without_normalisation_are_refused_by_name(method):
    policy = LinearPolicy(spaces.Box(-1.0, 1.0, shape=(2,)), spaces.Box(-1.0, 1.0, shape=(1,)))
    args = () if method == "observation_statistics" else (RunningMeanStd(shape=(2,)),)
    with pytest.raises(ValueError) as error:
        getattr(policy, method)(*args)
    assert str(error.value) == "this LinearPolicy was built with normalize_observations=False"
