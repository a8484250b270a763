"""The pybullet beam proxy's own machinery: isolation, pickling, friction pairs, leaks, the
Multigait's contact Jacobian and its time-step limits (the physics both backends share,
agreement with MuJoCo included, is in test_proxy_backends.py)."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import psutil
import pybullet
import pytest
from softproxy_bench.backends.pybullet import PybulletProxy, PybulletSettings, time_step_limit
from softproxy_bench.tasks.multigait import multigait_design, multigait_scene
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench.design import Scene
from softproxy_bench.simulation import SimulationDiverged

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))


def rollout(sims, actions, steps=30):
    """Drive several simulations with the same commands, interleaved step by step."""
    out = [[] for _ in sims]
    for command in actions:
        for sim in sims:
            sim.actuate(command)
        for _ in range(steps // 10):
            for i, sim in enumerate(sims):
                sim.step(10)
                out[i].append(
                    np.concatenate([sim.skeleton_points().ravel(), sim.object_pose("cube")])
                )
    return [np.array(o) for o in out]


COMMANDS = [np.array([0.0, 12.0, 0.0, 10.0, 0.0]), np.array([-5.0, 20.0, 8.0, 26.0, -0.05])]


def test_two_envs_in_one_process_do_not_share_state():
    """Two proxies stepped interleaved with different commands give, each, bit for bit what
    it gives alone: every proxy owns its physics clients."""
    design, scene = trunk_design(), trunk_scene()
    alone = [rollout([PybulletProxy(design, scene)], [c, c])[0] for c in COMMANDS]
    first, second = PybulletProxy(design, scene), PybulletProxy(design, scene)
    out = [[], []]
    for _ in range(2):
        for sim, command in zip((first, second), COMMANDS, strict=True):
            sim.actuate(command)
        for _ in range(3):
            for i, sim in enumerate((first, second)):
                sim.step(10)
                out[i].append(
                    np.concatenate([sim.skeleton_points().ravel(), sim.object_pose("cube")])
                )
    for together, single in zip(out, alone, strict=True):
        np.testing.assert_array_equal(np.array(together), single)


def test_reset_reproduces_a_fresh_proxy():
    """reset() rebuilds the world: no contact cache carries over between episodes."""
    design, scene = trunk_design(), trunk_scene()
    sim = PybulletProxy(design, scene)
    first = rollout([sim], COMMANDS)[0]
    sim.reset()
    np.testing.assert_array_equal(rollout([sim], COMMANDS)[0], first)


def test_pickle_in_contact_continues_identically():
    design, scene = trunk_design(), trunk_scene()
    sim = PybulletProxy(design, scene)
    sim.actuate(COMMANDS[0])
    sim.step(60)  # the trunk is pressing the cube
    assert pybullet.getContactPoints(physicsClientId=sim._client)
    clone = pickle.loads(pickle.dumps(sim))
    assert clone.time == sim.time
    np.testing.assert_array_equal(*rollout([sim, clone], COMMANDS[1:]))


def test_friction_pairs():
    """pybullet multiplies coefficients: each pair still gets the design's value."""
    design, scene = trunk_design(), trunk_scene()
    sim = PybulletProxy(design, scene)
    kw = {"physicsClientId": sim._client}

    def mu(body, link=-1):
        return pybullet.getDynamicsInfo(body, link, **kw)[1]

    robot, cube, floor = mu(sim._model.body, 2), mu(sim._model.objects["cube"]), mu(0)
    assert robot * cube == pytest.approx(design.friction)
    assert cube * floor == pytest.approx(scene.object("cube").friction)
    assert robot * floor == pytest.approx(design.friction)


def test_divergence_is_reported_never_nan():
    sim = PybulletProxy(trunk_design(), trunk_scene())
    sim.set_object_pose("cube", np.array([20.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    with pytest.raises(SimulationDiverged, match="box"):
        sim.step(1)
    sim.reset()
    pybullet.resetJointState(sim._model.body, 5, float("nan"), physicsClientId=sim._client)
    with pytest.raises(SimulationDiverged, match="non-finite"):
        sim.step(1)


def test_engine_settings_are_a_keyword():
    settings = PybulletSettings(solver_iterations=5, contact_armature=0.0)
    sim = PybulletProxy(trunk_design(), WEIGHTLESS, 0.02, settings=settings)
    assert sim.settings == settings and sim.dt == 0.02 and sim._shadow == -1
    sim.step(3)
    assert sim.time == pytest.approx(0.06)


def test_create_close_cycles_leak_no_clients():
    """200 create/close cycles: client ids are reused (never above 1: the proxy's and its
    mass-matrix shadow's) and the resident memory grows by less than 20 MB (measured:
    under 0.1 MB). close() is idempotent, and an unclosed proxy disconnects when collected."""
    design, scene = trunk_design(), trunk_scene()
    process = psutil.Process()
    PybulletProxy(design, scene).close()
    before = process.memory_info().rss
    highest = 0
    for _ in range(200):
        sim = PybulletProxy(design, scene)
        highest = max(highest, sim._client, sim._shadow)
        sim.close()
        sim.close()
    assert highest <= 1
    assert process.memory_info().rss - before < 20e6
    for _ in range(5):
        PybulletProxy(design, scene)  # dropped unclosed
    sim = PybulletProxy(design, scene)
    assert max(sim._client, sim._shadow) <= 1


# The Multigait: floating, branched, rectangular sections; its floor contacts are solved
# with the implicit springs (the module docstring).
def test_multigait_is_built_and_offered():
    design = multigait_design()
    assert PybulletProxy.supports(design) and PybulletProxy.supports(trunk_design())
    sim = PybulletProxy(design, WEIGHTLESS)
    positions, rotations = sim.frames()
    np.testing.assert_allclose(positions, sim._skeleton.positions, atol=1e-8)
    np.testing.assert_allclose(rotations, sim._skeleton.rotations, atol=1e-6)
    assert len(sim._joints) == 2 * 25 and sim._nb == 6  # the first segment is the free base
    sim.close()


def test_multigait_contact_jacobian_is_pybullets():
    """The floor spheres' contact-point Jacobian (base [ω, v] in its frame, then the
    joints) is pybullet's own (``calculateJacobian``, which works in the base frame),
    rotated to world, to 1e-7 — in a curled, tilted pose on the floor."""
    sim = PybulletProxy(multigait_design(), multigait_scene())
    sim.actuate(np.array([21.9, 21.9, 41.7, 41.7, 0.0, 0.0]))
    sim.step(25)
    kw, body, model = sim._kw, sim._model.body, sim._model
    q = [s[0] for s in pybullet.getJointStates(body, sim._joints, **kw)]
    com, quat = pybullet.getBasePositionAndOrientation(body, **kw)
    rotation = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
    points, gaps, jac = sim._sphere_contacts(com, rotation)
    assert len(points) == 30 and (gaps < 1e-3).sum() < 30  # legs lifted off the floor
    for s in range(len(points)):
        link = int(model.sphere_links[s])
        if link < 0:
            frame_position, frame_quat = com, quat
        else:
            frame_position, frame_quat = pybullet.getLinkState(
                body, link, computeForwardKinematics=1, **kw
            )[4:6]
        frame = np.array(pybullet.getMatrixFromQuaternion(frame_quat)).reshape(3, 3)
        local = frame.T @ (points[s] - np.array(frame_position))
        linear, _ = pybullet.calculateJacobian(
            body, link, local.tolist(), q, [0.0] * len(q), [0.0] * len(q), **kw
        )
        world = sim._basis.T @ jac[s]  # back from (normal, tangents) rows
        np.testing.assert_allclose(world, rotation @ np.array(linear), atol=1e-7)
    sim.close()


def test_time_step_limits_follow_the_parameters():
    """The largest dt is the tightest of the fastest ramp and, on a floating design's soft
    floor, the step whose sink ρ·g·h·max(τ, h) reaches the smallest frame radius; each
    moves with its parameter, and a dt beyond it is refused naming it."""
    trunk = trunk_design()
    low, high, rate = trunk.configuration_limits()
    limit, reason = time_step_limit(trunk, trunk_scene())
    assert limit == pytest.approx(np.min((high - low) / rate)) and "ramp" in reason
    walker, scene = multigait_design(), multigait_scene()
    radius = min(r for b in walker.beams for r in (b.radius_start, b.radius_end))
    settings = PybulletSettings()
    g = np.linalg.norm(scene.gravity)
    limit, reason = time_step_limit(walker, scene, settings)
    sink = settings.contact_softness * g * limit * max(settings.contact_time, limit)
    assert sink == pytest.approx(radius) and "sink" in reason
    softer = dataclasses.replace(settings, contact_softness=2 * settings.contact_softness)
    assert time_step_limit(walker, scene, softer)[0] < limit
    with pytest.raises(ValueError, match=r"dt = 0.6 s exceeds .*: a soft contact's sink"):
        PybulletProxy(walker, scene, dt=0.6)


def test_the_hinge_springs_explicit_part_bounds_the_step_below_theta_one_half():
    """Overdamped, a step scales a hinge's angle by 1 − h / (τ + θh): it stops decaying at
    h = 2τ / (1 − 2θ), so that bound (with its margin) limits dt for θ < 1/2 and nothing
    does from θ = 1/2 on."""
    beams = tuple(dataclasses.replace(b, damping_time=0.001) for b in trunk_design().beams)
    design, scene = dataclasses.replace(trunk_design(), beams=beams), trunk_scene()
    for theta in (0.0, 0.25):
        settings = PybulletSettings(implicit_stiffness=theta)
        limit, reason = time_step_limit(design, scene, settings)
        h = limit / settings.substeps
        assert h == pytest.approx(1.9 * 0.001 / (1 - 2 * theta)) and "hinge springs" in reason
        assert abs(1 - h / (0.001 + theta * h)) < 1  # still decays
        bound = h * 2 / 1.9  # 2τ / (1 − 2θ): the angle flips sign undamped
        assert 1 - bound / (0.001 + theta * bound) == pytest.approx(-1)
        with pytest.raises(ValueError, match=r"hinge springs' explicit part"):
            PybulletProxy(design, scene, dt=1.01 * limit, settings=settings)
    for theta in (0.5, 1.0):
        _, reason = time_step_limit(design, scene, PybulletSettings(implicit_stiffness=theta))
        assert "ramp" in reason
