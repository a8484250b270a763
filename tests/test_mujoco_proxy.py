"""Physics of the MuJoCo beam proxy against beam theory and contact facts."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from analytical import ARC_CASES, arc
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

import softproxy_bench  # noqa: F401
from softproxy_bench.design import Scene
from softproxy_bench.simulation import SimulationDiverged

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))


def settle(sim: MujocoProxy, command) -> None:
    sim.actuate(np.asarray(command, dtype=float))
    sim.step(300)  # 3 s: the ramps (at most 0.3 s) plus many damping times (0.05 s)


def beam_frames(sim: MujocoProxy, b: int) -> np.ndarray:
    positions, _ = sim.frames()
    return positions[sim._skeleton.beam_frames[b]]


@pytest.mark.parametrize("kappa", ARC_CASES.values(), ids=ARC_CASES.keys())
def test_constant_precurvature_gives_circular_arc(kappa):
    """Without gravity or contact, a pre-curvature κ bends a beam into an arc of curvature κ.

    Rigid segments of length ℓ turned by κℓ at each joint put the frames on a circle of
    radius ℓ / (2 sin(κℓ/2)), not 1/κ: a chord error of about (κℓ)²/24 of the length
    (measured at the tip, κ ≤ 25 1/m and ℓ = 13.9 mm: 0.17–0.39 % of the beam; 0.13–0.30 %
    with 8 segments), inside the 0.5 % of beam length asked for.
    The discrete circle itself must be met to round-off (that checks the lumped
    stiffnesses 2EI/ℓ at the root, EI/ℓ inside and the series value at the junction).
    """
    design = trunk_design()
    sim = MujocoProxy(design, WEIGHTLESS, dt=0.01)
    settle(sim, (*kappa, 0.0))
    x, y, z = np.eye(3)
    start, tangent = np.zeros(3), x
    for b, beam in enumerate(design.beams):
        ky, kz = kappa[2 * b], kappa[2 * b + 1]
        k, toward = (ky, y) if abs(ky) > 0 else (kz, z)
        # `toward` must stay perpendicular to the current tangent, in the bending plane.
        toward = toward - (toward @ tangent) * tangent
        toward /= np.linalg.norm(toward)
        ds = beam.length / beam.n_segments
        s = np.linspace(0.0, beam.length, beam.n_segments + 1)
        frames = beam_frames(sim, b)
        expected, end_tangent = arc(start, tangent, toward, k, s)
        error = np.linalg.norm(frames - expected, axis=1)
        assert error.max() < 0.005 * beam.length, f"beam {beam.name}: error {error.max():.2e} m"
        if abs(k) > 0 and np.allclose(tangent, x):  # the beams before it are straight
            k_discrete = 2 * np.sin(k * ds / 2) / ds
            discrete, _ = arc(start, tangent, toward, k_discrete, s * k / k_discrete)
            np.testing.assert_allclose(frames, discrete, atol=1e-6)
        start, tangent = expected[-1], end_tangent


def test_tendon_motor_ctrl_is_curvature():
    """The motor torque per unit ctrl is E·I: ctrl is the curvature in 1/m."""
    design = trunk_design()
    sim = MujocoProxy(design, WEIGHTLESS)
    for n, (beam, _) in enumerate(design.bending_dofs):
        assert sim.model.actuator_gear[n, 0] == pytest.approx(beam.bending_stiffness)


def test_base_follows_command_at_rate_limit():
    design = trunk_design()
    sim = MujocoProxy(design, WEIGHTLESS)
    sim.actuate(np.array([0, 0, 0, 0, -0.2]))
    sim.step(10)  # 0.1 s at 0.5 m/s: 0.05 m
    # The servo's implicit inertia (armature h·kv) lags it by under half a step's travel.
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.05, abs=0.5 * 0.5 * 0.01)
    sim.step(60)
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.2, abs=1e-3)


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
    with pytest.raises(ValueError, match="finite time step"):
        MujocoProxy(trunk_design(), trunk_scene(), dt=float("nan"))


def test_multigait_at_its_env_step_is_refused():
    """dt = 0.6 s (one step per env step) once ran the gait 1.43 m backward, 38 mm under the
    floor, unflagged."""
    with pytest.raises(ValueError, match="exceeds this model's largest time step"):
        gym.make("Multigait-Proxy-v0", dt=0.6)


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
