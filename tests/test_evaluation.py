"""evaluate() and ``softproxy evaluate``: diverged episodes are scored, medians, the table's
backend and task-dependent columns, the leaderboards' default seeds, episodes >= 1."""

from __future__ import annotations

from unittest import mock

import gymnasium as gym
import numpy as np
import pytest

from softproxy_bench import cli, registry
from softproxy_bench.evaluation import evaluate
from softproxy_bench.simulation import SimulationDiverged

TRUNK = "Trunk-Proxy-v0"
MULTIGAIT = "Multigait-Proxy-v0"


class DivergeAt(gym.Wrapper):
    """Makes the simulation diverge at env step ``step`` of the episodes reset with a seed
    in ``seeds``: the backend raises, so the env's own handling builds the info."""

    def __init__(self, env: gym.Env, step: int, seeds: set[int]) -> None:
        super().__init__(env)
        self.at, self.seeds = step, seeds
        self.steps, self.diverging = 0, False

    def reset(self, *, seed=None, options=None):
        self.steps, self.diverging = 0, seed in self.seeds
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.steps += 1
        if not (self.diverging and self.steps == self.at):
            return self.env.step(action)
        sim = self.env.unwrapped.simulation
        with mock.patch.object(sim, "step", side_effect=SimulationDiverged("forced")):
            return self.env.step(action)


def rollout(env: gym.Env, policy, seed: int, steps: int | None = None) -> dict:
    """The info of one episode's last step (or of step ``steps``), run by hand."""
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    for _ in range(steps or 10**6):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break
    return info


def table(capsys, argv: list[str]) -> list[dict[str, str]]:
    """The rows of the table ``softproxy evaluate`` prints, as {column: cell}."""
    assert cli.main(["evaluate", *argv]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("|")]
    header, _, *rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return [dict(zip(header, row, strict=True)) for row in rows]


def test_diverged_episode_is_a_failure_scored_at_its_last_valid_step():
    """Seed 1's episode diverges at its 3rd step: it counts as a failure, its distance is
    the one after step 2, and the mean and median include it."""
    env = gym.make(TRUNK)
    policy = registry.load_agent("scripted").policy(env)
    expected = [
        rollout(env, policy, 1, steps=2)["distance"],
        rollout(env, policy, 2)["distance"],
        rollout(env, policy, 3)["distance"],
    ]
    result = evaluate(DivergeAt(env, 3, {1}), policy, 3, seed=1)
    env.close()
    assert result.diverged == 1
    assert result.successes[0] is False
    assert result.final["distance"] == pytest.approx(np.mean(expected))
    assert result.median_final_distance == pytest.approx(np.median(expected))


def test_all_diverged_episodes_keep_the_distance_and_fail():
    """Diverging at the first step, an episode ends at its reset's figures."""
    env = gym.make(TRUNK)
    policy = registry.load_agent("scripted").policy(env)
    initial = [env.reset(seed=s)[1]["distance"] for s in (5, 6)]
    result = evaluate(DivergeAt(env, 1, {5, 6}), policy, 2, seed=5)
    env.close()
    assert result.diverged == 2 and result.success_rate == 0.0
    assert result.final["distance"] == pytest.approx(np.mean(initial))


def test_median_is_numpys_median_of_the_episodes():
    env = gym.make(TRUNK)
    policy = registry.load_agent("random").policy(env, seed=0)
    result = evaluate(env, policy, 5, seed=20)
    policy = registry.load_agent("random").policy(env, seed=0)
    finals = [rollout(env, policy, 20 + i)["distance"] for i in range(5)]
    env.close()
    assert result.median_final_distance == pytest.approx(np.median(finals))
    assert result.final_median["distance"] == pytest.approx(np.median(finals))
    assert result.mean_final_distance == pytest.approx(np.mean(finals))
    assert np.median(finals) != pytest.approx(np.mean(finals))  # the test tells them apart


@pytest.mark.parametrize(("env_id", "expected"), [(TRUNK, True), (MULTIGAIT, False)])
def test_only_a_task_with_a_success_state_reports_success(env_id, expected):
    env = gym.make(env_id)
    result = evaluate(env, registry.load_agent("random").policy(env), 1)
    env.close()
    assert result.has_success is expected


@pytest.mark.parametrize("episodes", [0, -1])
def test_evaluate_refuses_fewer_than_one_episode(episodes):
    env = gym.make(TRUNK)
    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        evaluate(env, registry.load_agent("random").policy(env), episodes)
    env.close()


@pytest.mark.parametrize("value", ["0", "-3", "two"])
def test_cli_refuses_fewer_than_one_episode(capsys, value):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["evaluate", TRUNK, "--agent", "random", "--episodes", value])
    captured = capsys.readouterr()
    assert exit_.value.code == 2
    assert captured.out == ""
    error = captured.err.strip().splitlines()[-1]
    assert "--episodes" in error and ">= 1" in error


def test_cli_table_has_the_backend_column(capsys):
    (row,) = table(capsys, [TRUNK, "--backend", "pybullet", "--agent", "random", "--episodes", "2"])
    assert row["backend"] == "pybullet"
    assert row["env"] == TRUNK


def test_cli_trunk_table_columns_and_default_seeds(capsys):
    (row,) = table(capsys, [TRUNK, "--agent", "scripted", "--episodes", "2"])
    assert row["backend"] == "mujoco"
    assert row["episodes (seeds)"] == "2 (10000–10001)"  # the leaderboards' seeds
    assert row["success"].endswith("%")
    assert {"distance mean (mm)", "distance median (mm)", "diverged"} <= set(row)
    env = gym.make(TRUNK)
    result = evaluate(env, registry.load_agent("scripted").policy(env), 2, seed=10_000)
    env.close()
    assert float(row["distance mean (mm)"]) == pytest.approx(
        1000 * result.mean_final_distance, abs=0.01
    )
    assert float(row["distance median (mm)"]) == pytest.approx(
        1000 * result.median_final_distance, abs=0.01
    )


def test_cli_multigait_table_has_no_success_column(capsys):
    (row,) = table(capsys, [MULTIGAIT, "--agent", "random", "--episodes", "2"])
    assert "success" not in row
    assert {"forward_distance mean (mm)", "forward_distance median (mm)"} <= set(row)
    assert "distance mean (mm)" not in row
