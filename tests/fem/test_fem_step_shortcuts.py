"""The Multigait FEM step's shortcuts: chord steps on a kept factorization in the floor
contact's Newton iteration, and a step matrix kept while the rotations barely change."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem.pneumatic_robot import PneumaticRobot
from softproxy_bench.tasks.multigait import GAIT, WalkForward

RESOLUTION = 0.75  # 2 680 nodes (at 0.5 one element spans a chamber's height)
DT = 0.02  # s, the pneumatic FEM's largest
STEPS = 2  # env steps of the gait: rear legs on, then the centre


def gait_start(max_chord: int | None, drift: float, dt: float = DT) -> tuple[np.ndarray, int]:
    """Skeleton points after every DT of the gait's first STEPS env steps, and the
    floor contact's factorizations (``max_chord`` None: the solver's default)."""
    task = WalkForward()
    sim = PneumaticRobot(
        task.design, task.scene, dt=dt, resolution=RESOLUTION, max_rotation_drift=drift
    )
    if max_chord is not None:
        sim.contact.max_chord = max_chord
    path, factorizations = [], 0
    for action in GAIT[:STEPS]:
        sim.actuate(task.command(np.asarray(action), "fem"))
        for _ in range(round(0.6 / DT)):
            for _ in range(round(DT / dt)):
                sim.step(1)
                factorizations += sim.last_solve.iterations
            path.append(sim.skeleton_points())
    return np.array(path), factorizations


@pytest.fixture(scope="module")
def runs():
    cases = {
        "newton": (0, 0.0),
        "chord": (None, 0.0),
        "kept matrix": (None, 0.005),
        "half dt": (0, 0.0, DT / 2),
    }
    return {name: gait_start(*case) for name, case in cases.items()}


def test_chord_steps_keep_the_answer_and_save_factorizations(runs):
    """Chord steps only finish what Newton converges to: each step still ends within the
    solver's tolerance (1e-9 m per step, 60 steps), with fewer factorizations (measured:
    9e-10 m apart, 127 factorizations against 265)."""
    newton, newton_factorizations = runs["newton"]
    chord, chord_factorizations = runs["chord"]
    assert np.abs(chord - newton).max() < 60 * 1e-9
    assert chord_factorizations < 0.85 * newton_factorizations, (
        chord_factorizations,
        newton_factorizations,
    )


def test_kept_step_matrix_errs_less_than_the_time_step(runs):
    """The default drift (0.005 rad) moves the points less than half as much as halving
    dt does: both are errors of the same linearly implicit step (the Jacobian's age
    against the step's length; measured 0.004 mm against 0.75 mm)."""
    exact, _ = runs["chord"]
    halved, _ = runs["half dt"]
    kept, _ = runs["kept matrix"]
    time_step_error = np.linalg.norm(halved - exact, axis=-1).max()
    reuse_error = np.linalg.norm(kept - exact, axis=-1).max()
    assert reuse_error < 0.5 * time_step_error, (reuse_error, time_step_error)
