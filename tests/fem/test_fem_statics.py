"""Static cantilever under gravity vs beam theory, and under a rotated setup."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import FEMSimulation, Material, TetMesh

# The beam: 0.3 × 0.03 × 0.03 m, E = 10 MPa, ν = 0.3, ρ = 1000 kg/m³, clamped at
# x = 0. Euler–Bernoulli tip deflection δ = q L⁴ / (8 E I) = 13.2 mm = 4.4 % of L: small
# enough that geometric nonlinearity changes δ by ~(δ/L)² ≈ 0.2 %; shear (Timoshenko)
# adds ~(E/G)(h/L)²/(3κ) ≈ 1 %. Beam theory is thus a 1–2 % reference; linear tets lock in
# bending (too stiff) and only approach it as the mesh is refined.
LENGTH, SIDE = 0.3, 0.03
MATERIAL = Material(young=1e7, poisson=0.3, density=1000.0)
G = 9.81
EULER_BERNOULLI = MATERIAL.density * G * SIDE**2 * LENGTH**4 / (8 * MATERIAL.young * SIDE**4 / 12)


def tip_deflection(cells, rotation: np.ndarray | None = None) -> float:
    """Mean tip deflection along gravity, m, of the beam meshed with ``cells``.

    The whole setup — mesh, clamp, gravity — is rotated by ``rotation`` (3, 3).
    """
    rotation = np.eye(3) if rotation is None else rotation
    box = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=cells)
    mesh = TetMesh(box.nodes @ rotation.T, box.tets)
    gravity = rotation @ np.array([0.0, 0.0, -G])
    sim = FEMSimulation(mesh, MATERIAL, fixed=box.nodes[:, 0] < 1e-9, gravity=gravity)
    sim.solve_static()
    tip = box.nodes[:, 0] > LENGTH - 1e-9
    down = gravity / G
    return float(((sim.positions[tip] - mesh.nodes[tip]) @ down).mean())


@pytest.fixture(scope="module")
def deflections():
    return {cells: tip_deflection(cells) for cells in [(20, 2, 2), (40, 4, 4), (80, 8, 8)]}


def test_cantilever_matches_euler_bernoulli_on_refined_mesh(deflections):
    """8 cubic cells through the thickness: within 5 % of δ = qL⁴/(8EI) (measured −4.2 %)."""
    assert deflections[(80, 8, 8)] == pytest.approx(EULER_BERNOULLI, rel=0.05)


def test_cantilever_error_falls_with_refinement(deflections):
    """Locking shrinks with h: measured errors −39 %, −14 %, −4.2 % (roughly ∝ h²)."""
    errors = [abs(d - EULER_BERNOULLI) / EULER_BERNOULLI for d in deflections.values()]
    assert errors[0] > errors[1] > errors[2]
    # Linear tets are always too stiff: the deflection approaches beam theory from below.
    assert all(d < EULER_BERNOULLI for d in deflections.values())


def test_rotated_cantilever_deflects_like_the_unrotated_one(deflections):
    """Mesh, clamp and gravity rotated 90° about z then about x: same physics.

    The corotational model is frame-independent; only round-off and the solver's
    tolerance (1e-6 of the load) differ, hence 1e-5 relative.
    """
    quarter_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    quarter_x = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    rotated = tip_deflection((40, 4, 4), quarter_x @ quarter_z)
    assert rotated == pytest.approx(deflections[(40, 4, 4)], rel=1e-5)


def test_static_solution_is_in_equilibrium():
    """Residual f_int + m g at the free nodes ≈ 0 (1e-6 of the weight, the tolerance)."""
    mesh = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))
    sim = FEMSimulation(mesh, MATERIAL, fixed=mesh.nodes[:, 0] < 1e-9, gravity=(0, 0, -G))
    iterations = sim.solve_static()
    assert iterations <= 10  # Newton with the exact tangent: quadratic convergence
    free = mesh.nodes[:, 0] > 1e-9
    residual = sim.elastic_state().forces + sim.masses[:, None] * np.array([0, 0, -G])
    weight = sim.masses.max() * G
    assert np.abs(residual[free]).max() < 1e-6 * weight
    # The clamp carries the whole weight.
    reaction = -residual[~free].sum(axis=0)
    assert reaction == pytest.approx([0.0, 0.0, sim.masses.sum() * G], abs=1e-6 * weight)


def test_prescribed_base_displacement_moves_the_body_rigidly():
    """No gravity, the clamped face translated: the whole body follows, no strain."""
    mesh = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(10, 2, 2))
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, MATERIAL, fixed=fixed, gravity=(0, 0, 0))
    shift = np.array([-0.05, 0.01, 0.0])
    sim.set_fixed_positions(mesh.nodes[fixed] + shift)
    sim.solve_static()
    np.testing.assert_allclose(sim.positions, mesh.nodes + shift, atol=1e-12)


def test_prescribed_base_rotation_moves_the_body_rigidly_and_stays_converged():
    """No gravity, the clamped face turned by 90°: the body follows as a rigid body to
    round-off (a convergence scaled by the jump's own residual stopped 0.2 µm from it on
    this mesh, 32 µm on a finer one), and solving again from that equilibrium converges at
    once (that scale raised SimulationDiverged there)."""
    mesh = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, MATERIAL, fixed=fixed, gravity=(0, 0, 0))
    quarter = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # about y
    sim.set_fixed_positions(mesh.nodes[fixed] @ quarter.T)
    sim.solve_static()
    np.testing.assert_allclose(sim.positions, mesh.nodes @ quarter.T, atol=1e-9)
    assert sim.solve_static() <= 1
