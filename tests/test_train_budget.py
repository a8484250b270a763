"""``--timesteps`` bounds every env step of training: sb3-ppo's warm start included, rsl-ppo's
whole iterations."""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import pytest
from softproxy_bench.agents import common, hyperparams, sb3
from softproxy_bench.agents.mlp import shipped_policies

ENV_ID = "Trunk-Proxy-v0"


class _Count(gym.Wrapper):
    """Adds every step of every env built to a shared tally."""

    total = 0

    def step(self, action: Any) -> Any:
        _Count.total += 1
        return super().step(action)


def test_defaults_are_the_shipped_policys_recipe() -> None:
    """A run without a budget trains as the shipped policy was (its card's recipe)."""
    card = json.loads(shipped_policies("sb3-ppo")[ENV_ID].with_suffix(".json").read_text())
    recipe, hp = card["hyperparameters"], hyperparams.defaults("sb3-ppo", "Trunk")
    assert {"timesteps", "bc_episodes", "bc_dagger_rounds", "val_episodes"} <= recipe.keys()
    shared = recipe.keys() & hp.keys()  # the card also records outcomes of the run
    assert {k: hp[k] for k in shared} == {k: recipe[k] for k in shared}


@pytest.mark.parametrize("budget", [600, 2048, 5000, 100_000])
def test_plan_fits_budget(budget: int) -> None:
    hp = sb3.budget_plan(hyperparams.defaults("sb3-ppo", "Trunk"), budget, episode_steps=20)
    rounds = 1 + hp["bc_dagger_rounds"]
    validation = 20 * hp["val_episodes"]
    warm = rounds * (20 * hp["bc_episodes"] + validation)
    ppo = hp["timesteps"]
    assert warm + ppo + validation * (ppo // hp["val_every"] + 1) <= budget
    assert ppo % (hp["n_steps"] * hp["n_envs"]) == 0


def test_train_counts_all_phases(tmp_path, monkeypatch, capsys) -> None:
    pytest.importorskip("stable_baselines3")
    real = sb3.make_env

    def counted(*args: Any, **kwargs: Any) -> gym.Env:
        return _Count(real(*args, **kwargs))

    # n_envs=1: a DummyVecEnv steps in this process, where the tally lives.
    monkeypatch.setattr(sb3, "make_env", counted)
    monkeypatch.setattr(common, "make_env", counted)
    monkeypatch.setattr(sb3, "finish", lambda *a, **k: None)  # held-out eval: not training
    _Count.total = 0
    budget = 2048
    sb3.SB3PPO.train(ENV_ID, out=tmp_path, timesteps=budget, n_envs=1, progress=False, bc_epochs=2)
    report = [line for line in capsys.readouterr().out.splitlines() if "env steps" in line]
    assert report and f"total {_Count.total}" in report[-1]
    assert 0 < _Count.total <= budget


@pytest.mark.parametrize("budget", [0, 39, 40, 700])
def test_ppo_budget_is_whole_rollouts_within_budget(budget: int) -> None:
    ppo = common.ppo_budget(budget, rollout=40)
    assert ppo % 40 == 0 and budget - 40 < ppo <= budget


def test_rsl_train_stays_within_budget(tmp_path, monkeypatch, capsys) -> None:
    """A budget that is no whole number of iterations (40 steps each with one env) is not
    rounded up: rsl-ppo takes the iterations that fit."""
    pytest.importorskip("rsl_rl")
    from softproxy_bench.agents import rsl

    real = rsl.make_env

    def counted(*args: Any, **kwargs: Any) -> gym.Env:
        return _Count(real(*args, **kwargs))

    # n_envs=1: a SyncVectorEnv steps in this process, where the tally lives.
    monkeypatch.setattr(rsl, "make_env", counted)
    monkeypatch.setattr(rsl, "finish", lambda *a, **k: None)  # held-out eval: not training
    _Count.total = 0
    budget = 300
    rsl.RslPPO.train(ENV_ID, out=tmp_path, timesteps=budget, n_envs=1, progress=False)
    report = [line for line in capsys.readouterr().out.splitlines() if "env steps" in line]
    assert report and f"total {_Count.total}" in report[-1]
    assert budget - 40 < _Count.total <= budget
