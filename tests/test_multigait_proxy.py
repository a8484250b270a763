"""The Multigait design, its WalkForward task and its floating beam proxy on MuJoCo."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from analytical import arc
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


def _settle(command) -> tuple[MujocoProxy, tuple[np.ndarray, np.ndarray]]:
    sim = MujocoProxy(multigait_design(), WEIGHTLESS, dt=0.01)
    sim.actuate(np.asarray(command, dtype=float))
    sim.step(300)  # the 0.3 s ramp and many damping times (0.05 s)
    return sim, sim.frames()


def test_centre_command_arches_the_spine_into_one_arc():
    """Free-floating and weightless, the centre pre-curvature κ bends both spine halves
    into one circular arc of curvature κ through the centre, toward −z at both ends
    (chord error of the 9.8 mm segments ≈ (κℓ)²/24 < 0.2 %; limit 0.5 % of the half)."""
    kappa = 20.0
    sim, (positions, rotations) = _settle([kappa, kappa, 0, 0, 0, 0])
    design = sim.design
    centre = positions[sim._skeleton.beam_frames[0][0]]
    # The centre frame's tangent is the arc's tangent half a segment in: undo that turn.
    ds = design.beams[0].length / design.beams[0].n_segments
    tilt = rotations[sim._skeleton.beam_frames[0][0]]
    tangent = np.cos(kappa * ds / 2) * tilt[:, 0] + np.sin(kappa * ds / 2) * tilt[:, 2]
    down = -tilt[:, 2] - (-tilt[:, 2] @ tangent) * tangent
    down /= np.linalg.norm(down)
    for b, direction in ((0, tangent), (1, -tangent)):
        beam = design.beams[b]
        s = np.linspace(0.0, beam.length, beam.n_segments + 1)
        expected, _ = arc(centre, direction, down, kappa, s)
        error = np.linalg.norm(positions[sim._skeleton.beam_frames[b]] - expected, axis=1)
        assert error.max() < 0.005 * beam.length, f"{beam.name}: {error.max():.2e} m"


@pytest.mark.parametrize("leg", range(4))
def test_leg_command_curls_the_leg_down_into_an_arc(leg):
    """A leg's pre-curvature curls it toward −z along an arc from its root, in the
    vertical plane of its splayed axis, with the rest of the body straight.

    Its frames lie on the discrete circle of rigid segments (radius ℓ / (2 sin(κℓ/2)))
    to round-off; that circle is within (κℓ)²/24 = 0.6 % of the length of the exact arc.
    """
    kappa = 40.0
    command = np.zeros(6)
    command[2 + leg] = kappa
    sim, (positions, rotations) = _settle(command)
    skeleton, design = sim._skeleton, sim.design
    b_leg = 3 + 2 * leg  # beams: spine halves, then (connector, leg) per leg
    b_conn = b_leg - 1
    conn_tip = skeleton.beam_frames[b_conn][-1]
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
    # The spine stays straight: its frames on one line.
    spine = positions[np.concatenate([skeleton.beam_frames[0], skeleton.beam_frames[1]])]
    centred = spine - spine.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[1] < 1e-5


def walk(sequence, steps: int = 12, params="nominal", **kwargs) -> float:
    """Forward distance (m) of the body centre after ``steps`` env steps of ``sequence``
    (the design's own parameters unless told: the calibrated proxy, like the FEM it is
    fitted to, barely walks with this gait — 0.09 mm a cycle against 1.46 mm)."""
    env = gym.make("Multigait-Proxy-v0", max_episode_steps=steps, params=params, **kwargs)
    env.reset(seed=0)
    for k in range(steps):
        _, _, _, _, info = env.step(np.asarray(sequence[k % len(sequence)], dtype=np.float32))
    env.close()
    return info["forward_distance"]


def test_gait_walks_forward_by_friction():
    """The paper's gait walks the proxy forward over 12 env steps; played backward it
    does not go as far; without friction it makes no net progress (< 10 %). The design's
    structure is tested: the nominal parameters, whose curvature limits are the authors'."""
    forward = walk(GAIT)
    assert forward > 5e-4, f"walked {forward * 1e3:.2f} mm"
    assert walk(GAIT[::-1]) < forward
    assert abs(walk(GAIT, friction=0.0)) < 0.1 * forward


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
