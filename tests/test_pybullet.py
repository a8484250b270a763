"""The pybullet beam proxy's own machinery: isolation, pickling, friction pairs, leaks, the
floor contacts' Jacobian and approach bound, and the time-step limits (the physics both
backends share, agreement with MuJoCo included, is in test_proxy_backends.py)."""

from __future__ import annotations

import dataclasses
import pickle

import gymnasium as gym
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
from softproxy_bench.watchdog import floor_heights, state_point_radii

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


def _curled_on_the_floor(robot: str) -> PybulletProxy:
    """A proxy in a curled pose with some frame spheres on the floor: the Multigait's legs
    curled (its body tilted), or the Trunk's tip half bent down into the floor with the
    base slid back."""
    if robot == "multigait":
        sim = PybulletProxy(multigait_design(), multigait_scene())
        sim.actuate(np.array([21.9, 21.9, 41.7, 41.7, 0.0, 0.0]))
    else:
        sim = PybulletProxy(trunk_design(), trunk_scene())
        sim.actuate(np.array([-10.0, 0.0, -25.0, 0.0, -0.05]))
    sim.step(25)
    return sim


def _base_frame(sim: PybulletProxy) -> tuple[tuple, tuple, np.ndarray]:
    kw, body = sim._kw, sim._model.body
    com, quat = pybullet.getBasePositionAndOrientation(body, **kw)
    return com, quat, np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)


@pytest.mark.parametrize("robot", ["multigait", "trunk"])
def test_floor_contact_jacobian_is_pybullets(robot):
    """The floor spheres' contact-point Jacobian (a floating base's [ω, v] in its frame,
    then the joints, the Trunk's base slide among them) is pybullet's own
    (``calculateJacobian``, which works in the base frame), rotated to world, to 1e-7 — in
    a curled pose on the floor."""
    sim = _curled_on_the_floor(robot)
    kw, body, model = sim._kw, sim._model.body, sim._model
    q = [s[0] for s in pybullet.getJointStates(body, sim._joints, **kw)]
    com, quat, rotation = _base_frame(sim)
    # A large free velocity: every sphere may reach the floor, so all are returned.
    points, gaps, jac = sim._sphere_contacts(com, rotation, np.full(sim._n, 1e3))
    assert len(points) == len(model.sphere_radii) and 0 < (gaps < 1e-3).sum() < len(points)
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


@pytest.mark.parametrize("robot", ["multigait", "trunk"])
def test_the_approach_bound_is_never_below_a_spheres_speed(robot):
    """The floor solve skips a step when no sphere can reach the floor: its bound on each
    sphere's approach, Σ |rate| · lever (a bound on its centre's speed), is at least the
    normal speed its Jacobian gives, for random generalized velocities in a curled pose (a
    bound too small would miss contacts)."""
    sim = _curled_on_the_floor(robot)
    com, _, rotation = _base_frame(sim)
    _, _, jac = sim._sphere_contacts(com, rotation, np.full(sim._n, 1e3))
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = rng.normal(size=sim._n) * rng.choice([1e-3, 1.0, 10.0], size=sim._n)
        speeds = np.abs(jac[:, 0] @ v)
        assert np.all(sim._levers @ np.abs(v) >= speeds * (1 - 1e-12))
    sim.close()


# Bang-bang actions from reset(seed=6) that pressed the Trunk's capsules, met by pybullet's
# solver only once inside, 20.6 mm under the floor at the 8th step (flagged, truncated).
HARD_PRESS = [
    [-1, 1, -1, -1, 1],
    [1, 1, 1, -1, 1],
    [-1, -1, -1, -1, -1],
    [-1, -1, -1, -1, 1],
    [-1, 1, -1, -1, 1],
    [1, -1, 1, 1, -1],
    [-1, 1, -1, 1, -1],
    [-1, 1, -1, -1, 1],
]


def test_a_hard_press_no_longer_sinks_the_trunk_through_the_floor():
    """Met by the frame spheres in the spring solve, which see the step's free motion
    coming, the hard press keeps the neutral fibre above the floor and the surface within
    3 mm of it at every step (its soft contacts, ρ = 0.1, sink 2.2 mm under the press; the
    env's tolerance is 10 mm for the fibre)."""
    env = gym.make("Trunk-Proxy-v0", backend="pybullet")
    env.reset(seed=6)
    task, sim = env.unwrapped.task, env.unwrapped.simulation
    floor, radii = task.scene.floor, state_point_radii(task.design)
    for action in HARD_PRESS:
        _, _, _, _, info = env.step(np.array(action, np.float32))
        assert not info["diverged"], info["diverged_reason"]
        heights = floor_heights(sim.skeleton_points(), floor.point, floor.normal)
        assert heights.min() > 0.0 and (radii - heights).max() < 3e-3
    env.close()


def test_an_engine_step_moves_the_joints_by_h_times_their_end_velocity():
    """The carried gap bound charges each engine step the motion h · v at the velocity the
    step ended with: pybullet must integrate joint positions semi-implicitly, q⁺ = q + h v⁺
    (measured exact to round-off; an explicit q⁺ = q + h v differs by up to 0.027 rad here)."""
    sim = PybulletProxy(trunk_design(), trunk_scene())
    body, joints, kw = sim._model.body, sim._joints, sim._kw
    rng = np.random.default_rng(0)
    low, high = sim.design.configuration_limits()[:2]
    for _ in range(5):
        sim.actuate(rng.uniform(low, high))
        for _ in range(10):
            before = np.array([s[0] for s in pybullet.getJointStates(body, joints, **kw)])
            sim.step(1)
            after = pybullet.getJointStates(body, joints, **kw)
            q, v = np.array([s[0] for s in after]), np.array([s[1] for s in after])
            np.testing.assert_allclose(q - before, sim._h * v, atol=1e-12)
    sim.close()


def test_skipping_the_floor_solve_far_from_the_floor_changes_nothing():
    """Between exact gap computations the floor solve carries a lower bound on each gap
    (the bound above, over every engine step) and skips the step while no sphere can reach
    the floor: the hard press, which lands on and leaves the floor, gives bit-identical
    states with the gaps computed on every engine step."""

    def press(sim: PybulletProxy) -> np.ndarray:
        out = []
        for action in HARD_PRESS:
            low, high = sim.design.configuration_limits()[:2]
            sim.actuate(low + (np.array(action) + 1) / 2 * (high - low))
            sim.step(30)
            out.append(sim.skeleton_points().copy())
        return np.array(out)

    carried = PybulletProxy(trunk_design(), trunk_scene())
    exact = PybulletProxy(trunk_design(), trunk_scene())
    solve = exact._floor_contacts

    def always_exact(*args):
        exact._gap_bound = None
        return solve(*args)

    exact._floor_contacts = always_exact
    np.testing.assert_array_equal(press(carried), press(exact))
    carried.close()
    exact.close()


def test_time_step_limits_follow_the_parameters():
    """The largest dt is the tightest of the fastest ramp and, on a soft floor, the step
    whose sink ρ·g·h·max(τ, h) reaches the smallest frame radius; each moves with its
    parameter, and a dt beyond it is refused naming it."""
    trunk = trunk_design()
    low, high, rate = trunk.configuration_limits()
    limit, reason = time_step_limit(trunk, WEIGHTLESS)
    assert limit == pytest.approx(np.min((high - low) / rate)) and "ramp" in reason
    settings = PybulletSettings()
    softer = dataclasses.replace(settings, contact_softness=2 * settings.contact_softness)
    for design, scene in ((trunk, trunk_scene()), (multigait_design(), multigait_scene())):
        radius = min(r for b in design.beams for r in (b.radius_start, b.radius_end))
        g = np.linalg.norm(scene.gravity)
        limit, reason = time_step_limit(design, scene, settings)
        sink = settings.contact_softness * g * limit * max(settings.contact_time, limit)
        assert sink == pytest.approx(radius) and "sink" in reason
        assert time_step_limit(design, scene, softer)[0] < limit
    walker, scene = multigait_design(), multigait_scene()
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
        assert "hinge springs" not in reason
