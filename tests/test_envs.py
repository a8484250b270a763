"""The Gymnasium contract, for every registered ID on every installed backend."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import fast_kwargs
from gymnasium.utils.env_checker import check_env

import softproxy_bench  # noqa: F401  (registers the IDs)


def make(env_id: str, backend: str, **kwargs) -> gym.Env:
    """The env on the backend, its action space seeded: a test's sampled actions are the
    same every run (unseeded, a random action that trips the watchdog made a step without
    reward terms now and then)."""
    env = gym.make(env_id, backend=backend, **fast_kwargs(env_id), **kwargs)
    env.action_space.seed(0)
    return env


def rollout(env: gym.Env, seed: int, n: int) -> tuple[np.ndarray, list[dict]]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    observations, infos = [obs], []
    for _ in range(n):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(observations), infos


def test_check_env_is_clean(env_id, backend):
    env = make(env_id, backend)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_spaces_are_float32_and_observations_finite(env_id, backend):
    env = make(env_id, backend)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    observations, infos = rollout(env, seed=1, n=10)
    assert np.all(np.isfinite(observations))
    assert all(env.observation_space.contains(o) for o in observations)
    assert not any(info["diverged"] for info in infos)


def test_deterministic_under_seed(env_id, backend):
    first, _ = rollout(make(env_id, backend), seed=7, n=6)
    second, _ = rollout(make(env_id, backend), seed=7, n=6)
    np.testing.assert_array_equal(first, second)


def test_starts_follow_the_seed(env_id, backend):
    env = make(env_id, backend)
    starts = [env.reset(seed=seed)[0] for seed in range(4)]
    assert len({s.tobytes() for s in starts}) == (4 if env.unwrapped.task.random_start else 1)


def test_reward_terms_sum_to_reward(env_id, backend):
    env = make(env_id, backend)
    env.reset(seed=3)
    for _ in range(5):
        _, reward, _, _, info = env.step(env.action_space.sample())
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert terms, "no reward_* terms in info"
        assert reward == pytest.approx(sum(terms.values()), rel=1e-12, abs=1e-12)


def test_info_keys(env_id, backend):
    env = make(env_id, backend)
    _, info = env.reset(seed=0)
    assert info["sim_time"] == 0.0 and info["is_success"] is False
    _, _, _, _, info = env.step(env.action_space.sample())
    control_dt = env.unwrapped.task.control_dt
    assert info["sim_time"] == pytest.approx(control_dt)
    assert isinstance(info["is_success"], bool)


def test_mass_centre_lies_inside_the_body(env_id, backend):
    """The robot's centre of mass lies within its surface's bounding box (it is in the
    convex hull of the body), at rest and after a step."""
    env = make(env_id, backend)
    env.reset(seed=1)
    sim = env.unwrapped.simulation
    for _ in range(2):
        centre, surface = sim.mass_centre(), sim.surface_vertices()
        assert centre.shape == (3,) and np.all(np.isfinite(centre))
        assert np.all(centre >= surface.min(axis=0) - 1e-6), (centre, surface.min(axis=0))
        assert np.all(centre <= surface.max(axis=0) + 1e-6), (centre, surface.max(axis=0))
        env.step(np.ones(env.action_space.shape, dtype=np.float32))
    env.close()


def test_pickled_env_continues_identically(env_id, backend):
    env = make(env_id, backend)
    env.reset(seed=5)
    action = env.action_space.sample()
    for _ in range(2):
        env.step(action)
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(2):
        a, *_ = env.step(action)
        b, *_ = clone.step(action)
        np.testing.assert_array_equal(a, b)


def test_async_vector_env_steps(env_id, backend):
    envs = gym.make_vec(
        env_id, num_envs=2, vectorization_mode="async", backend=backend, **fast_kwargs(env_id)
    )
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, *envs.single_observation_space.shape)
    for _ in range(2):
        obs, reward, *_ = envs.step(envs.action_space.sample())
    assert np.all(np.isfinite(obs)) and reward.shape == (2,)
    envs.close()


def test_bad_actions_raise_and_out_of_range_is_clipped(env_id, backend):
    env = make(env_id, backend)
    shape = env.action_space.shape
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(shape[0] + 1))
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(shape, np.nan))
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(shape, np.inf))
    big = np.full(shape, 5.0)
    clipped_env = make(env_id, backend)
    clipped_env.reset(seed=0)
    a, *_ = env.step(big)
    b, *_ = clipped_env.step(np.ones(shape))
    np.testing.assert_array_equal(a, b)


def test_unknown_backend_lists_installed(env_id, backend):
    with pytest.raises(ValueError, match=backend):
        gym.make(env_id, backend="no-such-engine")


def test_observation_layout_is_shared_across_fidelities():
    """One policy can act on both models of a robot: same observation space."""
    from softproxy_bench import registry

    by_task: dict[str, set] = {}
    for env_id, (task, _) in registry.env_ids().items():
        space = gym.make(env_id, **fast_kwargs(env_id)).observation_space
        by_task.setdefault(task, set()).add((space.shape, str(space.dtype)))
    assert all(len(layouts) == 1 for layouts in by_task.values()), by_task
