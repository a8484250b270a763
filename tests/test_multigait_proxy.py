"""The Multigait design and its WalkForward task (its proxy's physics on every backend is in
test_proxy_backends.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.tasks.multigait import GAIT, WalkForward, multigait_design

import softproxy_bench  # noqa: F401
from softproxy_bench.design import Scene

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))


def test_design_matches_the_reference_body():
    """Footprint ≈ 0.136 × 0.059 m, 35 g on the proxy, a closed outward surface whose
    volume is the footprint's pixelated area times the thickness."""
    design = multigait_design()
    low, high = design.body.bounds()
    assert high - low == pytest.approx([0.136, 0.059], rel=0.02)
    sim = MujocoProxy(design, WEIGHTLESS)
    root = sim.model.body("spine_front_0").id
    assert sim.model.body_subtreemass[root] == pytest.approx(design.mass, rel=1e-9)
    v, f = design.surface.vertices, design.surface.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), "the surface must be closed (every edge in two faces)"
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    top = f[np.all(v[f][:, :, 2] > 0, axis=1)]
    area = (
        0.5
        * np.linalg.norm(
            np.cross(v[top[:, 1]] - v[top[:, 0]], v[top[:, 2]] - v[top[:, 0]]), axis=1
        ).sum()
    )
    assert volume == pytest.approx(area * design.body.thickness, rel=1e-9)
    assert design.n_state_points == 20


def test_actions_map_to_groups_and_levels():
    task = WalkForward()
    assert task.action_space("proxy").shape == (3,) == task.action_space("fem").shape
    np.testing.assert_array_equal(task.levels([0.2, -0.5, 1.0]), [1, 0, 0, 1, 1])
    kappa = task.command(np.array([1.0, -1.0, -1.0]), "proxy")
    np.testing.assert_allclose(kappa, [21.9, 21.9, 0, 0, 0, 0])
    volumes = task.command(np.array([-1.0, 1.0, -1.0]), "fem")
    np.testing.assert_allclose(volumes, [0, 1.5e-6, 1.5e-6, 0, 0])
    free = WalkForward(all_or_nothing=False, symmetric=False)
    assert free.action_space("proxy").shape == (5,)
    np.testing.assert_allclose(free.levels([-1, 0, 1, 0.5, -0.5]), [0, 0.5, 1, 0.75, 0.25])


def test_observation_is_centred_points_and_velocity():
    """State points about their centroid and its velocity; the reward is the mass centre's
    forward displacement."""
    env = gym.make("Multigait-Proxy-v0")
    obs, info = env.reset(seed=0)
    sim = env.unwrapped.simulation
    points, velocity = obs[:60].reshape(20, 3), obs[60:]
    np.testing.assert_allclose(points.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_array_equal(velocity, 0.0)
    x0, centroid = info["x_position"], sim.skeleton_points().mean(axis=0)
    assert x0 == pytest.approx(sim.mass_centre()[0], abs=1e-12)
    obs, reward, _, _, info = env.step(np.array(GAIT[0], dtype=np.float32))
    assert reward == pytest.approx(info["x_position"] - x0, abs=1e-9)
    moved = sim.skeleton_points().mean(axis=0) - centroid
    np.testing.assert_allclose(obs[60:], moved / 0.6, rtol=1e-4, atol=1e-9)
