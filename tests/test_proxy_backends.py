"""Physics every beam-proxy backend must get right, each test run once per backend.

The proxies of both backends are the same model (rigid segments on lumped hinge springs
E·I/ℓ, the same damping and pre-curvature), so the same physical facts hold on each; a
fact checked per backend lives here, parametrized over ``BACKENDS``. Where the two copies
these tests were merged from asked different tolerances, each backend keeps its own (a
dict keyed by backend). Agreement between the backends is checked against ``REFERENCE``
for every other backend. Backend-specific settings and internals stay in
test_mujoco_proxy.py, test_pybullet.py and test_multigait_proxy.py.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from analytical import ARC_CASES, arc
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.backends.pybullet import PybulletProxy
from softproxy_bench.tasks.multigait import GAIT, WalkForward, multigait_design, multigait_scene
from softproxy_bench.tasks.trunk import LENGTH, trunk_design, trunk_scene

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench.design import Scene

# Named, not read from the registry: a backend that failed to import would silently drop
# out of a registry-built list (the registry only warns), and its tests with it.
BACKENDS = {"mujoco": MujocoProxy, "pybullet": PybulletProxy}
REFERENCE = "mujoco"  # the default proxy backend, which the others are compared with
OTHERS = [name for name in BACKENDS if name != REFERENCE]
OTHER_IDS = [f"{name}-vs-{REFERENCE}" for name in OTHERS]

WEIGHTLESS = Scene(gravity=(0.0, 0.0, 0.0))

per_backend = pytest.mark.parametrize("backend", list(BACKENDS), ids=list(BACKENDS))
against_reference = pytest.mark.parametrize("backend", OTHERS, ids=OTHER_IDS)


def settle(sim, command) -> None:
    sim.actuate(np.asarray(command, dtype=float))
    sim.step(300)  # 3 s: the ramps (at most 0.3 s) plus many damping times (0.05 s)


# ---------------------------------------------------------------------------- the Trunk

# Largest frame error from the analytic arc, as a fraction of the beam length. Both are
# the discrete chord's error, (κℓ)²/24 of the length: at most 0.39 % of a beam ("tip-half
# +z", 7 segments per half; 0.30 % with 8), on both backends. MuJoCo's copy asked 0.5 %,
# pybullet's 1 % (no reason recorded for the looser bound: its springs settle exactly on
# K q = G κ, as the 1e-6 m discrete-circle check below shows).
ARC_TOLERANCE = {"mujoco": 0.005, "pybullet": 0.01}


@per_backend
@pytest.mark.parametrize("kappa", ARC_CASES.values(), ids=ARC_CASES.keys())
def test_constant_precurvature_gives_circular_arc(backend, kappa):
    """Without gravity or contact, a pre-curvature κ bends a beam into an arc of curvature κ.

    Rigid segments of length ℓ turned by κℓ at each joint put the frames on a circle of
    radius ℓ / (2 sin(κℓ/2)), not 1/κ: a chord error of about (κℓ)²/24 of the length
    (measured at the tip, κ ≤ 25 1/m and ℓ = 13.9 mm: 0.17–0.39 % of the beam; 0.13–0.30 %
    with 8 segments), inside ``ARC_TOLERANCE`` of the beam length.
    The discrete circle itself must be met to 1e-6 m (that checks the lumped stiffnesses
    2EI/ℓ at the root, EI/ℓ inside and the series value at the junction).
    """
    design = trunk_design()
    sim = BACKENDS[backend](design, WEIGHTLESS, dt=0.01)
    settle(sim, (*kappa, 0.0))
    positions, _ = sim.frames()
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
        frames = positions[sim._skeleton.beam_frames[b]]
        expected, end_tangent = arc(start, tangent, toward, k, s)
        error = np.linalg.norm(frames - expected, axis=1)
        assert error.max() < ARC_TOLERANCE[backend] * beam.length, (
            f"beam {beam.name}: error {error.max():.2e} m"
        )
        if abs(k) > 0 and np.allclose(tangent, x):  # the beams before it are straight
            k_discrete = 2 * np.sin(k * ds / 2) / ds
            discrete, _ = arc(start, tangent, toward, k_discrete, s * k / k_discrete)
            np.testing.assert_allclose(frames, discrete, atol=1e-6)
        start, tangent = expected[-1], end_tangent
    sim.close()


# How far the base may be from the rate-limited command after 0.1 s, m. MuJoCo's servo has
# an implicit inertia (armature h·kv) that lags it by under half a step's travel (0.5 m/s
# × dt / 2; measured 1.6 mm); pybullet's base has no such lag (measured 0.04 mm) and its
# copy asked 1 mm.
BASE_LAG = {"mujoco": 0.5 * 0.5 * 0.01, "pybullet": 1e-3}


@per_backend
def test_base_follows_command_at_rate_limit(backend):
    sim = BACKENDS[backend](trunk_design(), WEIGHTLESS)
    sim.actuate(np.array([0, 0, 0, 0, -0.2]))
    sim.step(10)  # 0.1 s at 0.5 m/s: 0.05 m
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.05, abs=BASE_LAG[backend])
    sim.step(60)
    assert sim.skeleton_points()[0, 0] == pytest.approx(-0.2, abs=1e-3)
    sim.close()


@per_backend
def test_non_finite_time_step_is_refused(backend):
    with pytest.raises(ValueError, match="finite time step"):
        BACKENDS[backend](trunk_design(), trunk_scene(), dt=float("nan"))


# ------------------------------------------------------------------------ the Multigait


def settle_multigait(backend: str, command):
    sim = BACKENDS[backend](multigait_design(), WEIGHTLESS, dt=0.01)
    settle(sim, command)  # the 0.3 s ramp and many damping times (0.05 s)
    return sim, sim.frames()


# Largest frame error from the arc through the centre, as a fraction of a spine half. Both
# are the chord error of the 9.8 mm segments, ≈ (κℓ)²/24 < 0.2 % (measured 0.16 % on
# both backends). MuJoCo's copy asked 0.5 %, pybullet's 1 % (no reason recorded).
SPINE_TOLERANCE = {"mujoco": 0.005, "pybullet": 0.01}


@per_backend
def test_multigait_spine_arches_into_one_arc(backend):
    """Free-floating and weightless, the centre pre-curvature κ bends both spine halves
    into one circular arc of curvature κ through the centre, toward −z at both ends,
    within ``SPINE_TOLERANCE`` of a half's length."""
    kappa = 20.0
    sim, (positions, rotations) = settle_multigait(backend, [kappa, kappa, 0, 0, 0, 0])
    design, skeleton = sim.design, sim._skeleton
    centre = positions[skeleton.beam_frames[0][0]]
    # The centre frame's tangent is the arc's tangent half a segment in: undo that turn.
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
        assert error.max() < SPINE_TOLERANCE[backend] * beam.length, (
            f"{beam.name}: {error.max():.2e} m"
        )
    sim.close()


@pytest.mark.parametrize("leg", range(4))
@per_backend
def test_multigait_leg_curls_down_into_an_arc(backend, leg):
    """A leg's pre-curvature curls it toward −z along an arc from its root, in the
    vertical plane of its splayed axis, with the rest of the body straight.

    Its frames lie on the discrete circle of rigid segments (radius ℓ / (2 sin(κℓ/2)))
    to 1e-6 m; that circle is within (κℓ)²/24 = 0.6 % of the length of the exact arc, and
    the frames within 1 % of it (measured 0.5 %, the chord error).
    """
    kappa = 40.0
    command = np.zeros(6)
    command[2 + leg] = kappa
    sim, (positions, rotations) = settle_multigait(backend, command)
    skeleton, design = sim._skeleton, sim.design
    b_leg = 3 + 2 * leg  # beams: spine halves, then (connector, leg) per leg
    conn_tip = skeleton.beam_frames[b_leg - 1][-1]
    leg_frames = skeleton.beam_frames[b_leg]
    # The leg's rest frame expressed in the connector's frame, carried by its tip now.
    relative = skeleton.rotations[conn_tip].T @ skeleton.rotations[leg_frames[0]]
    frame = rotations[conn_tip] @ relative
    beam = design.beams[b_leg]
    s = np.linspace(0.0, beam.length, beam.n_segments + 1)
    ds = s[1]
    k_discrete = 2 * np.sin(kappa * ds / 2) / ds
    discrete, _ = arc(
        positions[conn_tip], frame[:, 0], -frame[:, 2], k_discrete, s * kappa / k_discrete
    )
    error = np.linalg.norm(positions[leg_frames] - discrete, axis=1)
    assert error.max() < 1e-6, f"{beam.name}: {error.max():.2e} m off the discrete circle"
    exact, _ = arc(positions[conn_tip], frame[:, 0], -frame[:, 2], kappa, s)
    assert np.linalg.norm(discrete - exact, axis=1).max() < (kappa * ds) ** 2 / 24 * beam.length
    error = np.linalg.norm(positions[leg_frames] - exact, axis=1)
    assert error.max() < 0.01 * beam.length, f"{beam.name}: {error.max():.2e} m"
    # The spine stays straight: its frames on one line.
    spine = positions[np.concatenate([skeleton.beam_frames[0], skeleton.beam_frames[1]])]
    assert np.linalg.svd(spine - spine.mean(axis=0), compute_uv=False)[1] < 1e-5
    sim.close()


@per_backend
def test_multigait_rests_on_the_floor(backend):
    """Flat on the floor under gravity it settles a few µm into it (the soft contacts;
    measured: pybullet 4–14 µm, MuJoCo 9–25 µm) and stays put (measured: pybullet 2 µm in
    the first second, 0.3 µm in the next; MuJoCo 0.01 µm)."""
    sim = BACKENDS[backend](multigait_design(), multigait_scene())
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


@per_backend
def test_multigait_walks_forward_by_friction(backend):
    """The paper's gait walks the proxy forward over 12 env steps; played backward it
    does not go as far; without friction it makes no net progress (< 10 %). The design's
    structure is tested: the nominal parameters, whose curvature limits are the authors'.

    Measured: MuJoCo 1.48 mm, reversed −1.41 mm, μ = 0 −0.012 mm; pybullet 1.20 mm,
    −0.94 mm, −0.013 mm.
    """
    _, forward = multigait_trajectory(backend)
    assert forward > 5e-4, f"walked {forward * 1e3:.2f} mm"
    _, backward = multigait_trajectory(backend, GAIT[::-1])
    assert backward < forward
    _, slipping = multigait_trajectory(backend, friction=0.0)
    assert abs(slipping) < 0.1 * forward


@per_backend
def test_multigait_is_deterministic(backend):
    """Two envs under one seed, and a reset one, give the same trajectory bit for bit."""
    first, _ = multigait_trajectory(backend, steps=3)
    second, _ = multigait_trajectory(backend, steps=3)
    np.testing.assert_array_equal(first, second)
    env = gym.make("Multigait-Proxy-v0", backend=backend, params="nominal")
    for _ in range(2):
        env.reset(seed=1)
        sim = env.unwrapped.simulation
        points = []
        for k in range(3):
            env.step(np.asarray(GAIT[k], dtype=np.float32))
            points.append(sim.skeleton_points().copy())
        np.testing.assert_array_equal(points, first[1:])
    env.close()


@per_backend
def test_multigait_at_its_env_step_is_refused(backend):
    """dt = 0.6 s (one step per env step) once ran the gait 1.43 m backward, 38 mm under the
    floor, unflagged (on MuJoCo)."""
    with pytest.raises(ValueError, match="exceeds this model's largest time step"):
        gym.make("Multigait-Proxy-v0", backend=backend, dt=0.6)


# ------------------------------------------------- agreement with the reference backend


@against_reference
def test_gravity_sag_agrees_with_the_reference(backend):
    """The springs are the same lumped E·I/ℓ as MuJoCo's: the static sag under gravity of a
    bent trunk agrees to 1e-5 m (measured ≈ 1e-6 m; the sag itself is ≈ 1 cm at the tip)."""
    design, scene = trunk_design(), Scene(gravity=(0.0, -9.81, 0.0))
    command = np.array([5.0, -10.0, 12.0, 8.0, -0.05])
    sim, reference = BACKENDS[backend](design, scene), BACKENDS[REFERENCE](design, scene)
    for s in (sim, reference):
        settle(s, command)
    np.testing.assert_allclose(sim.skeleton_points(), reference.skeleton_points(), atol=1e-5)
    sim.close()
    reference.close()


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


@against_reference
def test_trunk_trajectories_agree_with_the_reference(backend):
    """The same 10 actions (3 s, pushing the cube) on the MuJoCo and pybullet proxies give
    skeleton trajectories within 5 % of the trunk length, mean over time and points.

    Measured: 1.69 % mean, 12.9 % at the worst point and step, each backend on its own
    calibrated parameters. The models are the same (lumped stiffness, damping,
    pre-curvature); the integrators differ (MuJoCo implicitfast, pybullet backward Euler)
    and so do the contacts with the cube (MuJoCo's soft ones, and pybullet's constraint
    solver seeing the contact armature). Uniform random actions,
    which drag the trunk over the floor, disagree more: 0.7–2.2 % for seeds 0–5.
    """
    reference, other = skeleton_trajectory(REFERENCE), skeleton_trajectory(backend)
    error = np.linalg.norm(reference - other, axis=2)
    assert error.mean() < 0.05 * LENGTH, f"mean error {error.mean() / LENGTH:.2%} of the length"


@against_reference
def test_multigait_spine_arch_agrees_with_the_reference(backend):
    """The frames of the weightless spine arch (κ = 20 1/m at the centre) agree with
    MuJoCo's to 1e-4 m (measured 5e-5 m: the free body's drift while it bends differs
    between the integrators)."""
    command = [20.0, 20.0, 0, 0, 0, 0]
    sim, (positions, _) = settle_multigait(backend, command)
    reference, (expected, _) = settle_multigait(REFERENCE, command)
    np.testing.assert_allclose(positions, expected, atol=1e-4)
    sim.close()
    reference.close()


@against_reference
def test_multigait_gait_agrees_with_the_reference(backend):
    """The paper's gait, 12 env steps (7.2 s): the state points of the MuJoCo and pybullet
    proxies within 5 % of the robot's length (0.136 m), mean over time and points.

    Measured at dt = 0.01 s: 0.13 % mean, 0.36 % at the worst point and step (0.23 % and
    0.59 % at dt = 0.02 s, 0.32 % and 0.78 % at 0.03 s); with hard contacts
    (pybullet's ``contact_softness`` 0) 0.39 % and 1.1 %.
    """
    reference, _ = multigait_trajectory(REFERENCE)
    other, _ = multigait_trajectory(backend)
    error = np.linalg.norm(reference - other, axis=2)
    length = WalkForward.characteristic_length
    assert error.mean() < 0.05 * length, f"mean error {error.mean() / length:.2%}"
    assert error.max() < 0.05 * length, f"worst error {error.max() / length:.2%}"


# Not named env_id: tests/conftest.py parametrizes every test taking env_id and backend.
@pytest.mark.parametrize(
    "task_id, action",
    [("Trunk-Proxy-v0", (0.0, 0.5, 0.0, 0.5, 1.0)), ("Multigait-Proxy-v0", GAIT[3])],
    ids=["Trunk", "Multigait"],
)
@against_reference
def test_mass_centre_agrees_with_the_reference(backend, task_id, action):
    """Both engines put the same masses at the same places: the mass centres agree at rest
    (measured 9 µm Trunk, 1e-18 m Multigait) and follow the same motion to 5 % of it after
    3 env steps (measured 6 µm of 30 mm, 0.11 mm of 3.3 mm). The contact armature that
    pybullet's Trunk chain carries as mass must not count (it put the centre 60 mm off)."""
    centres = {}
    for name in (REFERENCE, backend):
        env = gym.make(task_id, backend=name, params="nominal").unwrapped
        env.reset(seed=0)
        rest = env.simulation.mass_centre()
        for _ in range(3):
            env.step(np.asarray(action, dtype=np.float32))
        centres[name] = rest, env.simulation.mass_centre()
        env.close()
    (rest_m, moved_m), (rest_b, moved_b) = centres[REFERENCE], centres[backend]
    assert np.abs(rest_m - rest_b).max() < 5e-5
    motion = np.abs(moved_m - rest_m).max()
    assert motion > 1e-3
    assert np.abs(moved_m - moved_b).max() < 0.05 * motion
