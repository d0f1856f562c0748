"""WeightPerturbation's defaults: those docs/USAGE.md states, the paper's update written into every paper entry,
and defaults that learn where the paper's unshaped update, the former defaults, does not."""

import ast
import inspect
import re
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.distributions import (
    DEFAULT_SIGMA,
    GaussianPerturbation,
    ReshapedGaussianPerturbation,
    ShellPerturbation,
)
from sb3_wp.zoo import CONFIG_DIR, config_entries, packaged_entry

USAGE = Path(__file__).resolve().parents[2] / "docs" / "USAGE.md"

#: The entries of the paper's tasks in the packaged wp.yml.
PAPER_ENTRIES = (
    "sb3_wp/QuadraticBowl-v0",
    "sb3_wp/CartPoleSwingUp-v0",
    "sb3_wp/CartPoleSwingUp-v1",
    "sb3_wp/FlappingPlate-v0",
)

#: The former defaults: the paper's update with the scale the signature gave it.
FORMER_DEFAULTS = {**PAPER_UPDATE, "learning_rate": 1.0, "noise_kwargs": {"sigma": 0.1}, "n_perturbations": 8}


def signature_defaults() -> dict:
    return {
        name: parameter.default
        for name, parameter in inspect.signature(WeightPerturbation.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }


def documented_defaults() -> dict:
    """The table of docs/USAGE.md's "Defaults" section: argument -> the default it states."""
    section = USAGE.read_text().split("\n## Defaults\n", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(\w+)` \| `([^`]+)` \|", section, flags=re.MULTILINE)
    assert rows, "docs/USAGE.md's Defaults section has no table of `argument` | `default` rows"
    return {name: ast.literal_eval(value) for name, value in rows}


def test_the_documented_defaults_are_the_signature_s():
    documented = documented_defaults()
    defaults = signature_defaults()
    sigma = documented.pop("sigma")
    assert documented == {name: defaults[name] for name in documented}
    for distribution in (GaussianPerturbation, ShellPerturbation, ReshapedGaussianPerturbation):
        assert inspect.signature(distribution.__init__).parameters["sigma"].default == sigma == DEFAULT_SIGMA


def test_the_docs_give_every_default_the_paper_s_update_changes():
    # Each knob of the paper's update that the defaults change has its row, with its evidence.
    changed = {name for name, value in FORMER_DEFAULTS.items() if signature_defaults().get(name) != value}
    assert changed - {"noise_kwargs"} <= set(documented_defaults())
    assert "sigma" in documented_defaults()


def test_every_entry_states_the_update_the_defaults_would_change():
    # Every packaged entry but the zoo's fallback says which update it trains, so no committed run moves with the
    # defaults; the paper's tasks train the paper's update.
    entries = config_entries(CONFIG_DIR / "wp.yml")
    for env_id in entries:
        if env_id == "default":
            continue
        entry = packaged_entry("wp", env_id)
        for key in (*PAPER_UPDATE, "learning_rate", "n_perturbations", "noise"):
            assert key in entry, f"{env_id} leaves {key} to the defaults"
        assert "sigma" in entry["noise_kwargs"], f"{env_id} leaves sigma to the defaults"
    for env_id in PAPER_ENTRIES:
        entry = packaged_entry("wp", env_id)
        assert {key: entry[key] for key in PAPER_UPDATE} == PAPER_UPDATE, env_id


def bowl_model(scale: float, **kwargs) -> tuple[WeightPerturbation, float]:
    # A bowl whose returns are scaled by `scale`: J(w) = scale |w|², from w0 = 1 (J0 = scale N).
    n_params = 5
    env = make_vec_env(
        "sb3_wp/QuadraticBowl-v0", n_envs=1, seed=0, env_kwargs=dict(n_params=n_params, matrix=scale * np.eye(n_params))
    )
    model = WeightPerturbation("LinearPolicy", env, seed=0, policy_kwargs=dict(initial_weight=1.0), **kwargs)
    return model, scale * n_params


def cost_ratio(model: WeightPerturbation, initial_cost: float) -> float:
    """:return: the bowl's closed-form cost at the trained weights over its cost at the start"""
    weights = model.policy.flat_parameters().double().numpy()
    return model.env.envs[0].unwrapped.cost(weights) / initial_cost


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_the_defaults_learn_at_any_reward_scale(scale):
    model, initial_cost = bowl_model(scale)
    model.learn(800)
    assert cost_ratio(model, initial_cost) < 0.1


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_the_former_defaults_stall_or_diverge_off_unit_scale(scale):
    # The same bowls, the same steps: Eq. 1's step is proportional to the returns, too short at 1e-3 and far too
    # long at 1e3 (the weights leave the bowl for its action bound).
    model, initial_cost = bowl_model(scale, **FORMER_DEFAULTS)
    model.learn(800)
    assert cost_ratio(model, initial_cost) > 0.9


def test_auto_normalisation_follows_the_policy_and_the_space():
    bowl, _ = bowl_model(1.0)
    assert bowl.normalize_observations is False  # a bounded space states its scale (the bowl's is the constant 1)
    hopper = WeightPerturbation("LinearPolicy", "Hopper-v5")
    assert hopper.normalize_observations is True and hopper.policy.normalize_observations
    grid = WeightPerturbation("BarycentricPolicy", "sb3_wp/CartPoleSwingUp-v1")
    assert grid.normalize_observations is False  # its policy acts on raw observations
    ray = WeightPerturbation("LinearPolicy", "Hopper-v5", evaluator="ray")
    assert ray.normalize_observations is False  # Ray replays whole episodes, without their states


def test_the_resolved_normalisation_is_saved_with_the_model(tmp_path):
    model = WeightPerturbation("LinearPolicy", "Hopper-v5")
    model.save(tmp_path / "hopper.zip")
    loaded = WeightPerturbation.load(tmp_path / "hopper.zip")
    assert loaded.normalize_observations is True and loaded.policy.normalize_observations
