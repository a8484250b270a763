"""Impossible physics is caught on the step it happens, and the MuJoCo Trunk no longer
makes it."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench.design import Beam, BendingDoF, RigidBox
from softproxy_bench.simulation import SimulationDiverged
from softproxy_bench.watchdog import (
    PENETRATION_TOLERANCE,
    Watchdog,
    actuation_speed_bound,
    box_distances,
)


class _Frozen:
    """A stand-in simulation: state points and one object's pose, set by hand."""

    def __init__(self, points: np.ndarray, cube_pose: np.ndarray) -> None:
        self.points, self.pose = points, cube_pose

    def skeleton_points(self) -> np.ndarray:
        return self.points

    def object_pose(self, name: str) -> np.ndarray:
        return self.pose


_HALF_CM_Z = np.array([0.0, 0.0, 0.005])  # m: 15 mm inside the cube from its +z face


def _trunk_watchdog() -> Watchdog:
    return Watchdog.for_model(trunk_design(), trunk_scene(), control_dt=0.3)


def _rest(watchdog: Watchdog) -> _Frozen:
    n = trunk_design().n_state_points
    points = np.column_stack([np.linspace(0.0, 0.195, n), np.zeros(n), np.zeros(n)])
    cube = watchdog.scene.object("cube")
    return _Frozen(points, np.array([*cube.position, 1.0, 0.0, 0.0, 0.0]))


def test_the_rest_state_passes():
    watchdog = _trunk_watchdog()
    sim = _rest(watchdog)
    watchdog.check(sim, watchdog.start(sim))


@pytest.mark.parametrize(
    ("move", "reason"),
    [
        (lambda s: s.points.__setitem__((5, 1), -0.055 - 1.5 * PENETRATION_TOLERANCE), "floor"),
        (lambda s: s.pose.__setitem__(1, s.pose[1] - 1.5 * PENETRATION_TOLERANCE), "'cube' is"),
        (
            lambda s: s.points.__setitem__(-1, s.pose[:3] - np.array([0.0, 0.0, 0.005])),
            "inside object",
        ),
        (lambda s: s.points.__setitem__((-1, 0), 5.0), "m/s over the step"),
        (lambda s: s.pose.__setitem__(0, 5.0), "'cube' moved"),
        (lambda s: s.points.__setitem__((3, 2), np.nan), "non-finite"),
    ],
    ids=["fibre-under-floor", "cube-in-floor", "fibre-in-cube", "robot-speed", "cube-speed", "nan"],
)
def test_each_impossible_state_is_named(move, reason):
    """Each check fires alone, on the state that breaks it, with the reason."""
    watchdog = _trunk_watchdog()
    sim = _rest(watchdog)
    before = watchdog.start(sim)
    sim.points, sim.pose = sim.points.copy(), sim.pose.copy()
    move(sim)
    with pytest.raises(SimulationDiverged, match=reason):
        watchdog.check(sim, before)


def test_box_distance_is_signed():
    box = RigidBox("b", (0.04, 0.08, 0.04), 0.01, (0.0, 0.0, 0.0))
    turned = np.array([0.0, 0.0, 0.0, math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
    points = np.array([[0.05, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.05, 0.0]])
    np.testing.assert_allclose(
        box_distances(box, np.array([0.0, 0, 0, 1, 0, 0, 0]), points), [0.03, -0.02, 0.01]
    )
    # A quarter turn about y swaps the x and z extents (both 0.02 m here): same distances.
    np.testing.assert_allclose(box_distances(box, turned, points), [0.03, -0.02, 0.01])


def test_actuation_bound_of_one_beam():
    """A straight beam of length ℓ bending at κ̇ moves its tip at κ̇·ℓ²/2; a fall through
    ℓ under g adds √(2gℓ)."""
    dof = BendingDoF(toward=(0.0, 1.0, 0.0), curvature_max=10.0, curvature_rate=40.0)
    beam = Beam(
        name="b", length=0.2, n_segments=5, young=1e6, mass=0.01,
        radius_start=0.01, radius_end=0.01, section_radius=0.01, dofs=(dof,),
    )  # fmt: skip
    design = dataclasses.replace(trunk_design(), beams=(beam,), base=None)
    assert actuation_speed_bound(design, 9.81) == pytest.approx(
        40.0 * 0.2**2 / 2 + math.sqrt(2 * 9.81 * 0.2)
    )
    faster = dataclasses.replace(beam, dofs=(dataclasses.replace(dof, curvature_rate=80.0),))
    assert actuation_speed_bound(dataclasses.replace(design, beams=(faster,)), 0.0) == (
        pytest.approx(80.0 * 0.2**2 / 2)
    )


def test_the_mujoco_cube_is_not_launched():
    """Bang-bang actions once sent the 4.2 g cube from 0.58 to 9.77 m/s within one 10 ms
    step (MuJoCo sized the contact forces without the base servo's implicit inertia) and
    2.6 m away. Nothing it hits can leave faster than twice the robot's fastest point (an
    elastic impact off an infinitely heavy pusher)."""
    env = gym.make("Trunk-Proxy-v0")
    env.reset(seed=0)
    unwrapped = env.unwrapped
    sim = unwrapped.simulation
    action = np.array([1, -1, -1, -1, -1], dtype=float)
    start = sim.object_pose("cube")[:3].copy()
    cube, points = start.copy(), sim.skeleton_points().copy()
    cube_speed = robot_speed = 0.0
    for t in range(10):
        sim.actuate(unwrapped.task.command(action * (-1) ** t, "proxy"))
        for _ in range(unwrapped.substeps):
            sim.step(1)
            now, now_points = sim.object_pose("cube")[:3], sim.skeleton_points()
            cube_speed = max(cube_speed, float(np.linalg.norm(now - cube)) / sim.dt)
            robot_speed = max(
                robot_speed, float(np.linalg.norm(now_points - points, axis=1).max()) / sim.dt
            )
            cube, points = now.copy(), now_points.copy()
    assert cube_speed <= 2 * robot_speed
    assert np.linalg.norm((cube - start)[[0, 2]]) < 0.4  # the trunk's reach from the cube


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_a_time_step_that_is_no_time_step_is_refused(dt):
    with pytest.raises(ValueError, match="dt must be a finite time step > 0 s"):
        gym.make("Trunk-Proxy-v0", dt=dt)


def test_an_invalid_reset_state_is_refused():
    """The reset state is checked as a step's: a cube placed in the floor is refused."""
    env = gym.make("Trunk-Proxy-v0")
    env.unwrapped.simulation.set_object_pose("cube", np.array([0.1, -0.05, 0.045, 1, 0, 0, 0]))
    env.unwrapped.simulation.reset = lambda: None  # keep the cube where it was put
    with pytest.raises(ValueError, match=r"reset state is invalid.*under the floor"):
        env.reset(seed=0)
