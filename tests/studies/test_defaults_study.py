"""experiments.defaults: the study behind WeightPerturbation's defaults, at a tiny budget, and its stored runs."""

import inspect
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from experiments import defaults as study
from experiments import plate, reshape_cartpole, swingup
from sb3_wp import WeightPerturbation
from sb3_wp.algorithm import PAPER_UPDATE
from sb3_wp.demo import DEMO_CONFIG
from sb3_wp.distributions import DEFAULT_SIGMA

ROOT = Path(__file__).resolve().parents[2]
STORED = ROOT / "docs" / "figures" / "defaults.json"


def test_the_chosen_candidate_is_the_signature_s_defaults():
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(WeightPerturbation.__init__).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }
    chosen = dict(study.VARIANTS[study.CHOSEN])
    assert chosen.pop("noise_kwargs") == {"sigma": DEFAULT_SIGMA}
    # "auto" resolves to True on the locomotion tasks (unbounded observations, a linear policy).
    assert chosen.pop("normalize_observations") is True and defaults["normalize_observations"] == "auto"
    assert chosen == {name: defaults[name] for name in chosen}


def test_the_chosen_candidate_trains_what_the_defaults_train():
    def trained(**kwargs):
        env = make_vec_env("Hopper-v5", n_envs=2, seed=0)
        model = WeightPerturbation("LinearPolicy", env, seed=0, **kwargs).learn(1)
        return model.policy.flat_parameters()

    assert th.equal(trained(), trained(**study.VARIANTS[study.CHOSEN]))


@pytest.mark.parametrize(
    "config",
    [
        swingup.SWINGUP_CONFIG,
        swingup.FINE_GRID_CONFIG,
        reshape_cartpole.QUICK_CONFIG,
        plate.PLATE_CONFIG,
        DEMO_CONFIG,
        study.PAPER_EQ1,
    ],
    ids=["swingup", "fine-grid", "reshape-cartpole-quick", "plate", "demo", "study-paper-eq1"],
)
def test_every_paper_config_trains_the_paper_s_update(config):
    assert {key: config[key] for key in PAPER_UPDATE} == PAPER_UPDATE
    assert "learning_rate" in config and "sigma" in config["noise_kwargs"]


def test_a_tiny_study_stores_every_run_and_resumes(tmp_path, monkeypatch):
    runs = study.run_study(["Hopper-v5"], ["ars-defaults", study.CHOSEN], [0], 1, 1, tmp_path, resume=False)
    stored = json.loads((tmp_path / "defaults.json").read_text())
    assert stored["runs"] == runs and [run["variant"] for run in runs] == ["ars-defaults", study.CHOSEN]
    for run in runs:
        assert run["num_timesteps"] >= 1 and len(run["eval_returns"]) == 1
        assert run["final_return"] == np.mean(run["eval_returns"])

    def no_training(*args):
        raise AssertionError("a resumed study retrained a stored run")

    monkeypatch.setattr(study, "train_and_score", no_training)
    assert study.run_study(["Hopper-v5"], ["ars-defaults"], [0], 1, 1, tmp_path, resume=True) == runs


def test_the_summary_table_gives_each_seed_and_their_mean():
    runs = [
        {"env_id": "Ant-v5", "variant": "ars-defaults", "final_return": value, "seed": seed}
        for seed, value in enumerate([499.4, 607.0])
    ]
    table = study.summary_table(runs)
    assert "| Ant-v5 | 553 (499, 607) |" in table


def test_the_stored_study_is_the_table_on_the_page():
    stored = json.loads(STORED.read_text())["runs"]
    assert study.summary_table(stored) in (ROOT / "docs" / "USAGE.md").read_text()
    # Every env stored has ARS's defaults, the former defaults and the chosen ones side by side, at one budget.
    for env_id in {run["env_id"] for run in stored}:
        variants = {run["variant"] for run in stored if run["env_id"] == env_id}
        assert {"ars-defaults", "wp-paper-eq1", study.CHOSEN} <= variants <= set(study.VARIANTS), env_id
    assert len({run["timesteps"] for run in stored}) == 1
