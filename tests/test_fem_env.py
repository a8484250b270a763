"""Trunk-FEM-v0: the FEM backend behind the Trunk task."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.tasks.trunk import CubePush

import softproxy_bench  # noqa: F401
from softproxy_bench.design import Material
from softproxy_bench.env import SoftRobotEnv

FAST = {"dt": 0.03, "backend_options": {"resolution": 1}}


def test_fem_env_shares_the_proxy_layout():
    fem = gym.make("Trunk-FEM-v0", **FAST)
    proxy = gym.make("Trunk-Proxy-v0")
    assert fem.action_space.shape == (9,) and proxy.action_space.shape == (5,)
    assert fem.observation_space == proxy.observation_space
    fem_sim, proxy_sim = fem.unwrapped.simulation, proxy.unwrapped.simulation
    assert fem_sim.surface_vertices().shape == proxy_sim.surface_vertices().shape
    # At rest both map the same shared surface and skeleton points: the FEM's sag under
    # gravity is the only difference (a few mm).
    fem.reset(seed=0)
    proxy.reset(seed=0)
    gap = np.linalg.norm(fem_sim.surface_vertices() - proxy_sim.surface_vertices(), axis=1)
    assert gap.max() < 0.01


def test_absurd_material_is_detected_and_truncates():
    """E = 0.01 Pa cannot carry the trunk's weight: its strain explodes within 0.1 s."""
    task = CubePush()
    task.design = dataclasses.replace(
        task.design, material=Material(young=0.01, poisson=0.3, density=1000.0)
    )
    env = SoftRobotEnv(task, fidelity="fem", **FAST)
    env.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.ones(9, dtype=np.float32))
        if truncated:
            break
    assert truncated and not terminated and info["diverged"] is True
    assert "strain" in info["diverged_reason"]
    assert np.all(np.isfinite(obs)) and reward == 0.0


def test_fem_core_raises_a_clear_error_on_divergence():
    from softproxy_bench.backends.fem.cable_robot import CableRobot

    from softproxy_bench.simulation import SimulationDiverged

    task = CubePush()
    design = dataclasses.replace(
        task.design, material=Material(young=0.01, poisson=0.3, density=1000.0)
    )
    sim = CableRobot(design, task.scene, dt=0.03, resolution=1)
    with pytest.raises(SimulationDiverged, match="strain"):
        sim.step(20)


def test_backend_that_cannot_build_the_design_is_refused():
    task = CubePush()
    task.design = dataclasses.replace(task.design, body=None)
    with pytest.raises(ValueError, match="'fem' cannot build the Trunk design"):
        SoftRobotEnv(task, fidelity="fem")


def test_trunk_fem_refuses_a_step_that_jumps_a_cable_over_its_stroke():
    """The short cables pull 15 mm at 0.1 m/s: a step beyond 0.15 s would command the
    whole stroke at once, and is refused with the limit named; a scaled rate moves it."""
    from softproxy_bench.backends.fem.backend import FEMBackend
    from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

    design, scene = trunk_design(), trunk_scene()
    assert FEMBackend.max_dt(design, scene) == pytest.approx(0.015 / 0.1)
    with pytest.raises(ValueError, match=r"dt = 0.2 s exceeds .* 0.15 s: the fastest actuator"):
        FEMBackend(design, scene, dt=0.2)
    faster = tuple(dataclasses.replace(c, rate=2 * c.rate) for c in design.cables)
    assert FEMBackend.max_dt(dataclasses.replace(design, cables=faster), scene) == pytest.approx(
        0.075
    )
