"""Agents: learners improve on random, the rsl-rl adapter's contract, the Trunk heuristic,
reproducible evaluation and policy cards. Small budgets (the file runs in a few minutes)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from softproxy_bench import cli, registry
from softproxy_bench.evaluation import IncompatiblePolicy, evaluate, make_env

ID = "Trunk-Proxy-v0"


@pytest.fixture(scope="module")
def random_baseline():
    env = make_env(ID)
    result = evaluate(env, registry.load_agent("random").policy(env), 10, seed=100)
    env.close()
    return result


def test_agents_are_entry_points():
    assert {"sb3-ppo", "rsl-ppo", "scripted", "random"} <= set(registry.agents())
    with pytest.raises(registry.AgentNotFound, match="installed agents"):
        registry.load_agent("no-such-agent")


#: Small budgets: sb3-ppo's warm start (behaviour cloning of the scripted push, one DAgger
#: round, model selection on validation goals) cut to a few episodes.
SHORT = {
    "sb3-ppo": {"bc_episodes": 6, "bc_dagger_rounds": 1, "val_episodes": 3, "val_every": 1024},
    "rsl-ppo": {},
}


@pytest.mark.parametrize("agent", ["sb3-ppo", "rsl-ppo"])
def test_short_training_beats_random(agent, tmp_path, random_baseline):
    """A few thousand steps end closer to the goal than uniform random actions on the same
    seeds, which fling the cube (and at least match their return)."""
    learner = registry.load_agent(agent)
    path = learner.train(
        ID,
        out=tmp_path,
        timesteps=2560,
        seed=0,
        n_envs=2,
        progress=False,
        eval_episodes=2,
        **SHORT[agent],
    )
    card = json.loads(path.with_suffix(".json").read_text())
    assert card["agent"] == agent and card["observation_shape"] == [53]
    assert card["action_shape"] == [5] and 0 < card["timesteps"] <= 2560  # the budget
    assert (tmp_path / "curve.csv").read_text().count("\n") > 2
    env = make_env(ID)
    trained = evaluate(env, learner.policy(env, path=path), 10, seed=100)
    env.close()
    assert trained.mean_return >= random_baseline.mean_return
    assert trained.mean_final_distance < random_baseline.mean_final_distance


def test_trunk_reward_is_zero_based():
    """Idling earns nothing, so ending an episode by success loses no future reward; the
    success step carries the bonus and an episode's distance terms sum to its progress."""
    env = make_env(ID)
    env.reset(seed=3)
    for _ in range(3):
        *_, step = env.step(np.array([0, 0, 0, 0, 1], np.float32))
        assert abs(step["reward_distance"]) < 1e-6 and step["reward_success"] == 0.0
    policy = registry.load_agent("scripted").policy(env)
    obs, start = env.reset(seed=10_000)
    progress = 0.0
    while True:
        obs, _, terminated, truncated, step = env.step(policy(obs))
        progress += step["reward_distance"]
        if terminated or truncated:
            break
    assert terminated and step["reward_success"] == 1.0
    assert progress == pytest.approx(1 - step["distance"] / start["distance"])
    env.close()


def test_rsl_adapter_contract():
    torch = pytest.importorskip("torch")
    from softproxy_bench.agents.rsl import make_vec_env

    env = make_vec_env(ID, 2, seed=0, env_kwargs={"max_episode_steps": 5})
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 53) and obs["policy"].dtype == torch.float32
    assert env.num_actions == 5 and env.max_episode_length == 5
    for step in range(1, 6):
        obs, rewards, dones, extras = env.step(torch.zeros(2, 5))
        assert obs["policy"].shape == (2, 53) and rewards.shape == (2,) and dones.shape == (2,)
        assert rewards.dtype == torch.float32 and dones.dtype == torch.float32
        assert extras["time_outs"].shape == (2,)
        if step < 5:
            assert not dones.any() and env.episode_length_buf.tolist() == [step, step]
    # The time limit: done, a time-out (bootstrapped), the reset obs returned, counters at 0.
    assert dones.tolist() == [1.0, 1.0] and extras["time_outs"].tolist() == [1.0, 1.0]
    assert env.episode_length_buf.tolist() == [0, 0]
    assert np.allclose(obs["policy"][:, :3].numpy(), 0.0)  # base back at x = 0
    assert "/episode/success_rate" in extras["log"]
    env.close()


def test_trunk_heuristic_pushes_cube_toward_goal(random_baseline):
    """At the default dt = 10 ms, the one every score is measured at (at 2.5 ms the proxy's
    contact flings the cube more often under this push). Now and then the cube is ejected
    at m/s speeds, which dominates the mean final distance (one flung cube in these ten
    put the push's mean, 0.48 m, above random's 0.43 m with 8 successes against 0), so
    the push must succeed more often than random, in half the episodes at least, and the
    typical (median) episode must end closer than it started."""
    env = gym.make(ID)
    initial = []
    for i in range(10):
        _, info = env.reset(seed=100 + i)
        initial.append(info["distance"])
    heuristic = evaluate(env, registry.load_agent("scripted").policy(env), 10, seed=100)
    finals = []
    policy = registry.load_agent("scripted").policy(env)
    for i in range(10):
        obs, info = env.reset(seed=100 + i)
        policy.reset(100 + i)
        for _ in range(20):
            obs, _, terminated, truncated, info = env.step(policy(obs))
            if terminated or truncated:
                break
        finals.append(info["distance"])
    env.close()
    assert np.isclose(np.mean(finals), heuristic.mean_final_distance)
    assert heuristic.success_rate > random_baseline.success_rate
    assert heuristic.success_rate >= 0.5
    assert np.median(finals) < np.median(initial)


def test_evaluate_is_reproducible():
    env = make_env(ID)
    policy = registry.load_agent("random").policy(env)
    first = evaluate(env, policy, 3, seed=7)
    second = evaluate(env, policy, 3, seed=7)
    env.close()
    assert first == second
    assert first.episodes == 3 and 0.0 <= first.success_rate <= 1.0
    assert "distance" in first.final


def test_policy_card_refuses_other_observation_layout(tmp_path):
    from softproxy_bench.agents.common import finish
    from softproxy_bench.agents.mlp import MLPPolicy, load_policy, save_policy

    rng = np.random.default_rng(0)
    policy = MLPPolicy(
        [rng.normal(size=(8, 53)) * 0.01, rng.normal(size=(5, 8)) * 0.01],
        [np.zeros(8), np.zeros(5)],
        "tanh",
        np.zeros(53),
        np.ones(53),
    )
    path = save_policy(policy, tmp_path / "p.npz")
    finish(
        policy,
        path,
        agent="sb3-ppo",
        env_id=ID,
        backend=None,
        env_kwargs=None,
        timesteps=0,
        seed=0,
        wall_time_s=1.0,
        hyperparameters={},
        eval_episodes=1,
    )
    env = make_env(ID)
    loaded = load_policy(path, env)
    obs, _ = env.reset(seed=0)
    assert np.allclose(loaded(obs), policy(obs))
    card_file = path.with_suffix(".json")
    card = json.loads(card_file.read_text())
    card["observation_shape"] = [60]
    card_file.write_text(json.dumps(card))
    with pytest.raises(IncompatiblePolicy, match="observation shape"):
        load_policy(path, env)
    env.close()
    assert cli.main(["evaluate", ID, "--policy", str(path), "--episodes", "1"]) == 2


def test_cli_evaluate_prints_table(capsys):
    assert cli.main(["evaluate", ID, "--agent", "random", "--episodes", "2", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "| random |" in out and "success" in out


def test_scripted_gait_walks_the_multigait_proxy_forward():
    """The scripted agent plays the task's gait: it walks forward over an episode (12
    steps), farther than random actions, and restarts its cycle per episode. On the
    design's own proxy: the calibrated one, like the FEM it is fitted to, walks 0.1 mm a
    cycle with this gait (the nominal 1.5 mm)."""

    env = gym.make("Multigait-Proxy-v0", params="nominal")
    scripted = registry.load_agent("scripted").policy(env)
    walked = evaluate(env, scripted, episodes=2, seed=0).final["forward_distance"]
    random = registry.load_agent("random").policy(env, seed=0)
    wandered = evaluate(env, random, episodes=3, seed=0).final["forward_distance"]
    assert walked > 1e-3 and walked > wandered
