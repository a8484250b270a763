"""The MuJoCo beam proxy's own settings: tendon gears, contacts, time-step limits, divergence
(the physics both backends share is in test_proxy_backends.py)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

import softproxy_bench  # noqa: F401
from softproxy_bench.design import Scene
from softproxy_bench.simulation import SimulationDiverged

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))


def test_tendon_motor_ctrl_is_curvature():
    """The motor torque per unit ctrl is E·I: ctrl is the curvature in 1/m."""
    design = trunk_design()
    sim = MujocoProxy(design, WEIGHTLESS)
    for n, (beam, _) in enumerate(design.bending_dofs):
        assert sim.model.actuator_gear[n, 0] == pytest.approx(beam.bending_stiffness)


def test_pushed_cube_moves_and_stays_on_floor():
    """Bending the base half toward +z sweeps the trunk into the cube's −z face."""
    env = gym.make("Trunk-Proxy-v0")
    env.reset(seed=0)
    sim = env.unwrapped.simulation
    start = sim.object_pose("cube")
    for _ in range(4):
        env.step(np.array([0.0, 0.6, 0.0, 0.2, 1.0], dtype=np.float32))
    end = sim.object_pose("cube")
    assert end[2] - start[2] > 0.005, "cube did not move in +z"
    # Resting on the floor: same height (the floor's penetration tolerance is < 1 mm)
    # and still upright (its +y axis vertical within 2°).
    assert end[1] == pytest.approx(start[1], abs=1e-3)
    _, qx, _, qz = end[3:]
    up_y = 1 - 2 * (qx * qx + qz * qz)
    assert up_y > np.cos(np.radians(2))


def test_cube_rests_without_contact():
    env = gym.make("Trunk-Proxy-v0")
    env.reset(seed=0)
    start = env.unwrapped.simulation.object_pose("cube")
    for _ in range(3):
        env.step(np.array([0, 0, 0, 0, 1], dtype=np.float32))
    np.testing.assert_allclose(env.unwrapped.simulation.object_pose("cube"), start, atol=1e-4)


def test_time_step_beyond_the_damping_limit_is_refused():
    """An overdamped hinge swings across its rest angle without decay at dt = 2τ and grows
    beyond: the limit keeps a margin (1.9τ), and dt = 2τ itself is refused, naming it."""
    design = trunk_design()
    beams = tuple(dataclasses.replace(b, damping_time=0.01) for b in design.beams)
    design = dataclasses.replace(design, beams=beams)
    assert MujocoProxy.max_dt(design, trunk_scene()) == pytest.approx(0.019)
    MujocoProxy(design, trunk_scene(), dt=0.019)
    with pytest.raises(ValueError, match=r"dt = 0.02 s exceeds .* 0.019 s: 1.9 times the shortest"):
        MujocoProxy(design, trunk_scene(), dt=0.02)


def test_a_state_mujoco_resets_is_reported_as_diverged():
    """MuJoCo resets a huge velocity to rest with only a warning: the run must not go on
    from rest as if nothing happened."""
    sim = MujocoProxy(trunk_design(), trunk_scene(), dt=0.01)
    sim.data.qvel[3] = 1e12  # beyond mjMAXVAL
    with pytest.raises(SimulationDiverged, match="reset its state"):
        sim.step(3)


def test_env_truncates_on_divergence():
    env = gym.make("Trunk-Proxy-v0", dt=0.03)
    env.reset(seed=0)
    env.unwrapped.simulation.data.qvel[3] = 1e12  # beyond mjMAXVAL: MuJoCo resets
    obs, reward, terminated, truncated, info = env.step(np.ones(5, dtype=np.float32))
    assert truncated and not terminated and info["diverged"] is True
    assert "diverged_reason" in info and np.all(np.isfinite(obs)) and reward == 0.0


def test_a_step_that_would_sink_the_fibre_into_the_floor_is_refused():
    """MuJoCo softens a contact to twice the step: the resting sink (1 − d)·d·g·(ζ·2dt)²
    reaches the smallest frame radius at the limit (the Multigait at 0.1 s once sank its
    fibre 30 mm under the floor); a dt beyond it is refused, naming the sink."""
    from softproxy_bench.tasks.multigait import multigait_design, multigait_scene

    design, scene = multigait_design(), multigait_scene()
    limit, reason = MujocoProxy.time_step_limit(design, scene)
    model = MujocoProxy(design, scene, dt=0.01).model
    d, ratio = model.pair_solimp[:, 1], model.pair_solref[:, 1]
    radius = min(r for b in design.beams for r in (b.radius_start, b.radius_end))
    g = np.linalg.norm(scene.gravity)
    sink = ((1 - d) * d * ratio**2).max() * g * (2 * limit) ** 2
    assert sink == pytest.approx(radius) and "sink" in reason
    with pytest.raises(ValueError, match=r"dt = 0.05 s exceeds .*: a soft contact's resting sink"):
        MujocoProxy(design, scene, dt=0.05)
