"""Linear solvers: every installed one solves the FEM step matrix exactly, across steps."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import FEMSimulation, Material, TetMesh, available_solvers
from softproxy_bench.backends.fem.linsolve import default_solver, make_solver


@pytest.fixture(scope="module")
def matrices():
    """Step matrices A of two consecutive steps of a sagging beam (same pattern)."""
    mesh = TetMesh.box(size=(0.2, 0.02, 0.02), cells=(12, 2, 2))
    sim = FEMSimulation(mesh, Material(1e6, 0.3, 1000.0), fixed=mesh.nodes[:, 0] < 1e-9)
    out = []
    for _ in range(2):
        step = sim.begin_step()
        out.append(step.matrix.copy())
        step.commit()
        sim.step(5)
    return out


@pytest.mark.parametrize("name", available_solvers())
def test_solver_is_exact_and_refactors(matrices, name):
    """Residual ≤ 1e-8 relative for one and several right-hand sides, after a refactor.

    Direct solvers reach ~1e-14; the PCG ones stop at their rtol 1e-8 — either far below
    what moves a tip by a micrometre here.
    """
    solver = make_solver(name)
    rng = np.random.default_rng(0)
    for A in matrices:
        solver.factorize(A)
        b = rng.standard_normal(A.shape[0])
        x = solver.solve(b)
        assert np.linalg.norm(A @ x - b) <= 1e-8 * np.linalg.norm(b)
        B = rng.standard_normal((A.shape[0], 3))
        X = solver.solve(B)
        assert X.shape == B.shape
        assert np.linalg.norm(A @ X - B) <= 1e-8 * np.linalg.norm(B)


def test_unknown_solver_lists_the_available_ones():
    with pytest.raises(ValueError, match=f"available: .*{default_solver()}"):
        make_solver("no-such-solver")


def test_default_solver_is_available():
    assert default_solver() in available_solvers()
