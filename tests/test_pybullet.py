"""Physics of the pybullet beam proxy: beam theory, agreement with MuJoCo, isolation, leaks."""

from __future__ import annotations

import dataclasses
import pickle

import gymnasium as gym
import numpy as np
import psutil
import pybullet
import pytest
from analytical import ARC_CASES, arc
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.backends.pybullet import PybulletParams, PybulletProxy, time_step_limit
from softproxy_bench.tasks.multigait import GAIT, WalkForward, multigait_design, multigait_scene
from softproxy_bench.tasks.trunk import LENGTH, trunk_design, trunk_scene

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench.design import Scene
from softproxy_bench.simulation import SimulationDiverged

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))


def settle(sim, command) -> None:
    sim.actuate(np.asarray(command, dtype=float))
    sim.step(300)  # 3 s: the ramps (at most 0.3 s) plus many damping times (0.05 s)


@pytest.mark.parametrize("kappa", ARC_CASES.values(), ids=ARC_CASES.keys())
def test_constant_precurvature_gives_circular_arc(kappa):
    """Without gravity or contact, a pre-curvature κ bends a beam into an arc of curvature κ.

    All frames lie within 1 % of the beam length of the analytic arc; the error is the
    discrete chord's, about (κℓ)²/24 of the length (measured with 7 segments per half: at
    most 0.39 % of a beam, "tip-half +z"; 0.30 % with 8). The discrete circle of rigid
    segments turned by κℓ (κℓ/2 at the root, the series split at the junction) is met to
    1e-6 m: the implicit springs settle exactly on K q = G κ.
    """
    design = trunk_design()
    sim = PybulletProxy(design, WEIGHTLESS, dt=0.01)
    settle(sim, (*kappa, 0.0))
    positions, _ = sim.frames()
    x, y, z = np.eye(3)
    start, tangent = np.zeros(3), x
    for b, beam in enumerate(design.beams):
        ky, kz = kappa[2 * b], kappa[2 * b + 1]
        k, toward = (ky, y) if abs(ky) > 0 else (kz, z)
        toward = toward - (toward @ tangent) * tangent
        toward /= np.linalg.norm(toward)
        ds = beam.length / beam.n_segments
        s = np.linspace(0.0, beam.length, beam.n_segments + 1)
        frames = positions[sim._skeleton.beam_frames[b]]
        expected, end_tangent = arc(start, tangent, toward, k, s)
        error = np.linalg.norm(frames - expected, axis=1)
        assert error.max() < 0.01 * beam.length, f"beam {beam.name}: error {error.max():.2e} m"
        if abs(k) > 0 and np.allclose(tangent, x):  # the beams before it are straight
            k_discrete = 2 * np.sin(k * ds / 2) / ds
            discrete, _ = arc(start, tangent, toward, k_discrete, s * k / k_discrete)
            np.testing.assert_allclose(frames, discrete, atol=1e-6)
        start, tangent = expected[-1], end_tangent
    sim.close()


def test_gravity_sag_matches_mujoco():
    """The springs are the same lumped E·I/ℓ as MuJoCo's: the static sag under gravity of a
    bent trunk agrees to 1e-5 m (measured ≈ 1e-6 m; the sag itself is ≈ 1 cm at the tip)."""
    design, scene = trunk_design(), Scene(gravity=(0.0, -9.81, 0.0))
    command = np.array([5.0, -10.0, 12.0, 8.0, -0.05])
    pb, mj = PybulletProxy(design, scene), MujocoProxy(design, scene)
    for sim in (pb, mj):
        settle(sim, command)
    np.testing.assert_allclose(pb.skeleton_points(), mj.skeleton_points(), atol=1e-5)
    pb.close()


def test_base_follows_command_at_rate_limit():
    sim = PybulletProxy(trunk_design(), WEIGHTLESS)
    sim.actuate(np.array([0, 0, 0, 0, -0.2]))
    sim.step(10)  # 0.1 s at 0.5 m/s: 0.05 m
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.05, abs=1e-3)
    sim.step(60)
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.2, abs=1e-3)
    sim.close()


# A sweep into the cube, lifts, twists and base moves, all inside the actions' range.
CROSS_ACTIONS = np.array(
    [
        [0.0, 0.6, 0.0, 0.2, 1.0],
        [0.0, 0.6, 0.0, 0.2, 1.0],
        [0.5, 0.3, -0.4, 0.6, 0.5],
        [-0.3, 0.8, 0.2, -0.5, 0.0],
        [0.2, -0.6, 0.6, 0.3, -0.5],
        [0.0, 0.0, 0.0, 0.0, 1.0],
        [0.7, 0.2, 0.5, 0.1, 0.3],
        [-0.2, -0.3, -0.5, -0.8, 0.8],
        [0.4, 0.9, -0.1, 0.3, 0.2],
        [0.0, 0.5, 0.9, 0.0, -1.0],
    ],
    dtype=np.float32,
)


def skeleton_trajectory(backend: str) -> np.ndarray:
    env = gym.make("Trunk-Proxy-v0", backend=backend)
    obs, _ = env.reset(seed=0)
    points = [obs[:48].reshape(16, 3)]
    for action in CROSS_ACTIONS:
        obs, *_ = env.step(action)
        points.append(obs[:48].reshape(16, 3))
    env.close()
    return np.array(points)


def test_trajectories_agree_with_mujoco():
    """The same 10 actions (3 s, pushing the cube) on the MuJoCo and pybullet proxies give
    skeleton trajectories within 5 % of the trunk length, mean over time and points.

    Measured: 0.81 % mean, 4.0 % at the worst point and step (0.39 % and 1.8 % while
    MuJoCo's trunk met the floor with its capsules rather than frame spheres). The models are
    the same (lumped stiffness, damping, pre-curvature); the integrators differ (MuJoCo
    implicitfast, here backward Euler) and so do the contacts (MuJoCo's soft ones, and
    pybullet's constraint solver seeing the contact armature). Uniform random actions,
    which drag the trunk over the floor, disagree more: 0.7–2.2 % for seeds 0–5.
    """
    mujoco, pybullet_ = skeleton_trajectory("mujoco"), skeleton_trajectory("pybullet")
    error = np.linalg.norm(mujoco - pybullet_, axis=2)
    assert error.mean() < 0.05 * LENGTH, f"mean error {error.mean() / LENGTH:.2%} of the length"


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


def test_params_are_a_keyword():
    params = PybulletParams(solver_iterations=5, contact_armature=0.0)
    sim = PybulletProxy(trunk_design(), WEIGHTLESS, 0.02, params=params)
    assert sim.params == params and sim.dt == 0.02 and sim._shadow == -1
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


def test_multigait_rests_on_the_floor():
    """Flat on the floor under gravity it settles a few µm into it (the soft contacts of
    ``contact_softness``; measured 4–14 µm, MuJoCo's 9–25 µm) and stays put (measured: 2 µm
    in the first second, 0.3 µm in the next; MuJoCo's 0.01 µm)."""
    sim = PybulletProxy(multigait_design(), multigait_scene())
    rest = sim.skeleton_points()
    sim.step(100)
    settled = sim.skeleton_points()
    sink = rest[:, 2] - settled[:, 2]
    assert np.all((sink > 1e-6) & (sink < 5e-5)), sink
    np.testing.assert_allclose(settled[:, :2], rest[:, :2], atol=1e-5)
    sim.step(100)
    np.testing.assert_allclose(sim.skeleton_points(), settled, atol=1e-6)
    sim.close()


def multigait_trajectory(backend: str, sequence=GAIT, steps: int = 12, params="nominal", **kwargs):
    """State points after reset and after each of ``steps`` env steps of ``sequence``, and
    the forward distance walked (m). The design's own parameters, as the figures below
    were measured (the calibrated proxies, fitted to a FEM that does not walk with this
    gait, walk 0.02–0.09 mm a cycle, and each backend has its own)."""
    env = gym.make(
        "Multigait-Proxy-v0", backend=backend, max_episode_steps=steps, params=params, **kwargs
    )
    env.reset(seed=0)
    sim = env.unwrapped.simulation
    points = [sim.skeleton_points().copy()]
    for k in range(steps):
        *_, info = env.step(np.asarray(sequence[k % len(sequence)], dtype=np.float32))
        points.append(sim.skeleton_points().copy())
    env.close()
    return np.array(points), info["forward_distance"]


def test_multigait_gait_agrees_with_mujoco():
    """The paper's gait, 12 env steps (7.2 s): the state points of the MuJoCo and pybullet
    proxies within 5 % of the robot's length (0.136 m), mean over time and points.

    Measured at dt = 0.01 s: 0.13 % mean, 0.36 % at the worst point and step (0.23 % and
    0.59 % at dt = 0.02 s, 0.32 % and 0.78 % at 0.03 s); with hard contacts
    (``contact_softness`` 0) 0.39 % and 1.1 %.
    """
    mujoco, _ = multigait_trajectory("mujoco")
    pybullet_, _ = multigait_trajectory("pybullet")
    error = np.linalg.norm(mujoco - pybullet_, axis=2)
    length = WalkForward.characteristic_length
    assert error.mean() < 0.05 * length, f"mean error {error.mean() / length:.2%}"
    assert error.max() < 0.05 * length, f"worst error {error.max() / length:.2%}"


def test_multigait_walks_forward_by_friction():
    """On pybullet too the gait walks forward, played backward it goes less far, and
    without friction it makes no net progress (< 10 %).

    Measured (MuJoCo in brackets): 1.20 mm (1.48), reversed −0.94 mm (−1.41), μ = 0
    −0.013 mm (−0.012).
    """
    _, forward = multigait_trajectory("pybullet")
    assert forward > 5e-4, f"walked {forward * 1e3:.2f} mm"
    _, backward = multigait_trajectory("pybullet", GAIT[::-1])
    assert backward < forward
    _, slipping = multigait_trajectory("pybullet", friction=0.0)
    assert abs(slipping) < 0.1 * forward


def test_multigait_is_deterministic():
    """Two envs under one seed, and a reset one, give the same trajectory bit for bit."""
    first, _ = multigait_trajectory("pybullet", steps=3)
    second, _ = multigait_trajectory("pybullet", steps=3)
    np.testing.assert_array_equal(first, second)
    env = gym.make("Multigait-Proxy-v0", backend="pybullet", params="nominal")
    for _ in range(2):
        env.reset(seed=1)
        sim = env.unwrapped.simulation
        points = []
        for k in range(3):
            env.step(np.asarray(GAIT[k], dtype=np.float32))
            points.append(sim.skeleton_points().copy())
        np.testing.assert_array_equal(points, first[1:])
    env.close()


def _settle_multigait(command):
    sim = PybulletProxy(multigait_design(), WEIGHTLESS, dt=0.01)
    settle(sim, command)
    return sim, sim.frames()


def test_multigait_spine_arches_into_one_arc():
    """Free-floating and weightless, the centre pre-curvature bends both spine halves into
    one arc of curvature κ through the centre (within 1 % of a half's length; measured
    0.12 %, the chord error) and the frames agree with MuJoCo's to 1e-4 m (measured
    5e-5 m: the free body's drift while it bends differs between the integrators)."""
    kappa = 20.0
    command = [kappa, kappa, 0, 0, 0, 0]
    sim, (positions, rotations) = _settle_multigait(command)
    design, skeleton = sim.design, sim._skeleton
    centre = positions[skeleton.beam_frames[0][0]]
    ds = design.beams[0].length / design.beams[0].n_segments
    tilt = rotations[skeleton.beam_frames[0][0]]
    tangent = np.cos(kappa * ds / 2) * tilt[:, 0] + np.sin(kappa * ds / 2) * tilt[:, 2]
    down = -tilt[:, 2] - (-tilt[:, 2] @ tangent) * tangent
    down /= np.linalg.norm(down)
    for b, direction in ((0, tangent), (1, -tangent)):
        beam = design.beams[b]
        s = np.linspace(0.0, beam.length, beam.n_segments + 1)
        expected, _ = arc(centre, direction, down, kappa, s)
        error = np.linalg.norm(positions[skeleton.beam_frames[b]] - expected, axis=1)
        assert error.max() < 0.01 * beam.length, f"{beam.name}: {error.max():.2e} m"
    mujoco = MujocoProxy(design, WEIGHTLESS)
    settle(mujoco, command)
    np.testing.assert_allclose(positions, mujoco.frames()[0], atol=1e-4)
    sim.close()


@pytest.mark.parametrize("leg", range(4))
def test_multigait_leg_curls_down_into_an_arc(leg):
    """A leg's pre-curvature curls it toward −z from its root, on the discrete circle of
    its rigid segments to 1e-6 m, within 1 % of its length of the exact arc (measured
    0.5 %, the chord error (κℓ)²/24); the spine stays straight."""
    kappa = 40.0
    command = np.zeros(6)
    command[2 + leg] = kappa
    sim, (positions, rotations) = _settle_multigait(command)
    skeleton, design = sim._skeleton, sim.design
    b_leg = 3 + 2 * leg
    conn_tip = skeleton.beam_frames[b_leg - 1][-1]
    leg_frames = skeleton.beam_frames[b_leg]
    relative = skeleton.rotations[conn_tip].T @ skeleton.rotations[leg_frames[0]]
    frame = rotations[conn_tip] @ relative
    beam = design.beams[b_leg]
    s = np.linspace(0.0, beam.length, beam.n_segments + 1)
    ds = s[1]
    k_discrete = 2 * np.sin(kappa * ds / 2) / ds
    discrete, _ = arc(
        positions[conn_tip], frame[:, 0], -frame[:, 2], k_discrete, s * kappa / k_discrete
    )
    np.testing.assert_allclose(positions[leg_frames], discrete, atol=1e-6)
    exact, _ = arc(positions[conn_tip], frame[:, 0], -frame[:, 2], kappa, s)
    error = np.linalg.norm(positions[leg_frames] - exact, axis=1)
    assert error.max() < 0.01 * beam.length, f"{beam.name}: {error.max():.2e} m"
    spine = positions[np.concatenate([skeleton.beam_frames[0], skeleton.beam_frames[1]])]
    assert np.linalg.svd(spine - spine.mean(axis=0), compute_uv=False)[1] < 1e-5
    sim.close()


@pytest.mark.parametrize(
    "env_id, action",
    [("Trunk-Proxy-v0", (0.0, 0.5, 0.0, 0.5, 1.0)), ("Multigait-Proxy-v0", GAIT[3])],
)
def test_mass_centre_agrees_with_mujoco(env_id, action):
    """Both engines put the same masses at the same places: the mass centres agree at rest
    (measured 9 µm Trunk, 1e-18 m Multigait) and follow the same motion to 5 % of it after
    3 env steps (measured 6 µm of 30 mm, 0.11 mm of 3.3 mm). The contact armature that
    pybullet's Trunk chain carries as mass must not count (it put the centre 60 mm off)."""
    centres = {}
    for backend in ("mujoco", "pybullet"):
        env = gym.make(env_id, backend=backend, params="nominal").unwrapped
        env.reset(seed=0)
        rest = env.simulation.mass_centre()
        for _ in range(3):
            env.step(np.asarray(action, dtype=np.float32))
        centres[backend] = rest, env.simulation.mass_centre()
        env.close()
    (rest_m, moved_m), (rest_b, moved_b) = centres["mujoco"], centres["pybullet"]
    assert np.abs(rest_m - rest_b).max() < 5e-5
    motion = np.abs(moved_m - rest_m).max()
    assert motion > 1e-3
    assert np.abs(moved_m - moved_b).max() < 0.05 * motion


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
    params = PybulletParams()
    g = np.linalg.norm(scene.gravity)
    limit, reason = time_step_limit(walker, scene, params)
    sink = params.contact_softness * g * limit * max(params.contact_time, limit)
    assert sink == pytest.approx(radius) and "sink" in reason
    softer = dataclasses.replace(params, contact_softness=2 * params.contact_softness)
    assert time_step_limit(walker, scene, softer)[0] < limit
    with pytest.raises(ValueError, match=r"dt = 0.6 s exceeds .*: a soft contact's sink"):
        PybulletProxy(walker, scene, dt=0.6)
