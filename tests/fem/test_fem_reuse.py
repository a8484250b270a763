"""A factorization kept across steps (``max_rotation_drift``) on the Trunk: accuracy."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from softproxy_bench.backends.fem.cable_robot import CableRobot
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

DURATION = 1.0  # s
RATE = 0.005  # m/s: a slow curl, the benchmark's push (fast swings refactor every step)


def cable_pull(dt: float, drift: float) -> tuple[np.ndarray, int]:
    """Skeleton points every 0.01 s while cable 1 is pulled in at RATE, and the
    factorizations made."""
    design = trunk_design()
    robot = CableRobot(design, trunk_scene(), dt=dt, resolution=1, max_rotation_drift=drift)
    command = np.zeros(len(design.cables) + 1)
    path = []
    for k in range(round(DURATION / 0.01)):
        command[1] = RATE * 0.01 * (k + 1)
        robot.actuate(command)
        robot.step(round(0.01 / dt))
        path.append(robot.skeleton_points())
    return np.array(path), robot.fem.factorizations


@pytest.fixture(scope="module")
def paths():
    return {key: cable_pull(*key) for key in ((0.01, 0.0), (0.005, 0.0), (0.01, 0.005))}


def test_kept_factorization_errs_less_than_the_time_step(paths):
    """The default drift (0.005 rad) moves the points less than halving dt does.

    Both are errors of the same linearly implicit Euler step: the Jacobian's age against
    the step's length. Half of the time-step error is the bound (measured at resolution
    1: 0.022 mm against 1.06 mm, 51 factorizations in 100 steps).
    """
    exact, _ = paths[0.01, 0.0]
    halved, _ = paths[0.005, 0.0]
    kept, factorizations = paths[0.01, 0.005]
    time_step_error = np.linalg.norm(halved - exact, axis=-1).max()
    reuse_error = np.linalg.norm(kept - exact, axis=-1).max()
    assert reuse_error < 0.5 * time_step_error, (reuse_error, time_step_error)
    # ... while skipping a good share of the factorizations.
    assert factorizations < 0.75 * DURATION / 0.01


def test_pickled_robot_keeps_the_reused_factorization():
    """A copy continues bit for bit: it rebuilds the factorization the original holds."""
    robot = CableRobot(trunk_design(), trunk_scene(), dt=0.01, resolution=1)
    robot.step(30)  # sagging under gravity, then nearly still: the factorization is kept
    clone = pickle.loads(pickle.dumps(robot))
    before = robot.fem.factorizations
    robot.step(10)
    clone.step(10)
    assert robot.fem.factorizations - before < 10
    np.testing.assert_array_equal(robot.skeleton_points(), clone.skeleton_points())
