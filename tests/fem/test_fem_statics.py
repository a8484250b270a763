"""Static cantilever under gravity vs Timoshenko's beam, and under a rotated setup."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import FEMSimulation, Material, QuadraticTetMesh, TetMesh

# The beam: 0.3 × 0.03 × 0.03 m, E = 10 MPa, ν = 0.3, ρ = 1000 kg/m³, clamped at x = 0,
# sagging under its own weight q = ρ g A. Timoshenko's tip deflection (Timoshenko & Gere,
# *Mechanics of Materials*) δ = q L⁴/(8 E I) + q L²/(2 κ G A), κ = 5/6 for a square
# section: 13.38 mm, 1.04 % above Euler–Bernoulli's bending term alone (the shear term,
# (E/G)(a/L)²/(3κ) of it). The converged 3-D answer lies 1.05 % under Timoshenko
# (benchmarks/fem_convergence.py, Richardson on P2 meshes): the clamp keeps the root's
# fibres from their Poisson contraction (−0.9 %) and the 4.4 % sag stiffens the beam
# geometrically (−0.15 %) — two effects beam theory leaves out, which here happen to cancel
# the shear term. Linear tets lock in bending (too stiff) and approach it from below.
LENGTH, SIDE = 0.3, 0.03
MATERIAL = Material(young=1e7, poisson=0.3, density=1000.0)
G = 9.81
AREA, INERTIA = SIDE**2, SIDE**4 / 12
LOAD = MATERIAL.density * G * AREA  # N/m
SHEAR_MODULUS = MATERIAL.young / (2 * (1 + MATERIAL.poisson))
TIMOSHENKO = LOAD * LENGTH**4 / (8 * MATERIAL.young * INERTIA) + LOAD * LENGTH**2 / (
    2 * 5 / 6 * SHEAR_MODULUS * AREA
)
P1_CELLS = [(20, 2, 2), (40, 4, 4), (80, 8, 8)]


def rotation_about(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def static_positions(
    cells, rotation: np.ndarray | None = None, quadratic: bool = False, tol: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """(rest, solved) node positions, m, of the beam meshed with ``cells`` (linear tets, or
    quadratic ones with ``quadratic``), the whole setup — mesh, clamp, gravity — rotated by
    ``rotation`` (3, 3)."""
    rotation = np.eye(3) if rotation is None else rotation
    box = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=cells)
    mesh = TetMesh(box.nodes @ rotation.T, box.tets)
    mesh = QuadraticTetMesh(mesh) if quadratic else mesh
    fixed = (mesh.nodes @ rotation)[:, 0] < 1e-9
    sim = FEMSimulation(mesh, MATERIAL, fixed=fixed, gravity=rotation @ np.array([0.0, 0.0, -G]))
    sim.solve_static(tol=tol)
    return mesh.nodes, sim.positions.copy()


def tip_deflection(cells, quadratic: bool = False) -> float:
    """Mean downward deflection of the tip face's nodes, m."""
    rest, solved = static_positions(cells, quadratic=quadratic)
    tip = rest[:, 0] > LENGTH - 1e-9
    return float((rest[tip, 2] - solved[tip, 2]).mean())


@pytest.fixture(scope="module")
def deflections():
    return [tip_deflection(cells) for cells in P1_CELLS]


def test_linear_tets_converge_monotonically_toward_timoshenko(deflections):
    """Locking shrinks with h: the sag grows with each halving of the cells and stays under
    Timoshenko (measured −39.7, −15.3, −5.17 %), each halving cutting the gap by more than
    2.5 (measured 2.60 and 2.96; h² convergence would cut it by 4, less while locking
    dominates); the finest within 6 % (measured 5.17 %, of which 1.05 % is the 3-D limit's)."""
    gaps = [1.0 - d / TIMOSHENKO for d in deflections]
    assert 0.0 < gaps[2] < gaps[1] < gaps[0]
    assert gaps[0] > 2.5 * gaps[1] and gaps[1] > 2.5 * gaps[2], gaps
    assert gaps[2] < 0.06, gaps


def test_quadratic_tets_match_timoshenko_within_their_mesh_error():
    """P2 on 20 × 2 × 2 cells (1 025 nodes): between 2 % and 1 % under Timoshenko (measured
    −1.54 %): the 3-D limit's −1.05 % and what the mesh stiffens (P2 on 10, 20, 40 cells
    along: −3.17, −1.54, −1.16 %, approaching the limit from below). E 0.5 % higher or 1 %
    lower leaves the band."""
    error = tip_deflection((20, 2, 2), quadratic=True) / TIMOSHENKO - 1.0
    assert -0.02 < error < -0.01, error


def test_obliquely_rotated_cantilever_is_the_rotated_solution():
    """Mesh, clamp and gravity turned by 0.7 rad about (1, 2, 3): every node ends at the
    rotated image of the unrotated solution (an isotropic, frame-independent model). Solved
    to 1e-10 of the load, so 1e-9 of the sag (measured 3e-14: round-off). A rotation by
    quarter turns about the axes only permutes the grid: a material anisotropic with cubic
    symmetry (shear stiffness ×1.2 in the rest axes) passes it and fails this one."""
    rotation = rotation_about((1.0, 2.0, 3.0), 0.7)
    rest, solved = static_positions((20, 2, 2), tol=1e-10)
    _, rotated = static_positions((20, 2, 2), rotation, tol=1e-10)
    sag = np.abs(solved - rest).max()
    np.testing.assert_allclose(rotated, solved @ rotation.T, rtol=0, atol=1e-9 * sag)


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


@pytest.mark.parametrize("cells", [(20, 2, 2), (40, 4, 4)])
def test_clamp_turned_obliquely_by_a_quarter_turn_carries_the_body_rigidly(cells):
    """No load, the clamped face jumped through 90° about (1, 2, 3): the body ends at the
    rigidly rotated rest pose within 1e-9 m (measured 5e-16 and 1e-14 m), and solving
    again from that equilibrium returns at once. A convergence scaled by the residual just
    after the jump stopped 6.2 µm and 26 nm from it, and from there took 2 more iterations
    or raised SimulationDiverged (its target, 1e-6 of round-off, out of reach)."""
    mesh = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=cells)
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, MATERIAL, fixed=fixed, gravity=(0, 0, 0))
    quarter = rotation_about((1.0, 2.0, 3.0), np.pi / 2)
    sim.set_fixed_positions(mesh.nodes[fixed] @ quarter.T)
    sim.solve_static()
    np.testing.assert_allclose(sim.positions, mesh.nodes @ quarter.T, rtol=0, atol=1e-9)
    assert sim.solve_static() <= 1
    np.testing.assert_allclose(sim.positions, mesh.nodes @ quarter.T, rtol=0, atol=1e-9)
