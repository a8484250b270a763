"""Implicit-Euler dynamics: energy, fixed and driven nodes, divergence, constraint hooks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from softproxy_bench.backends.fem import FEMSimulation, Material, SimulationDiverged, TetMesh

MATERIAL = Material(young=1e6, poisson=0.3, density=1000.0)


@pytest.fixture(scope="module")
def mesh():
    return TetMesh.box(size=(0.2, 0.02, 0.02), cells=(20, 2, 2))


def clamped(mesh, **kwargs) -> FEMSimulation:
    return FEMSimulation(mesh, MATERIAL, fixed=mesh.nodes[:, 0] < 1e-9, **kwargs)


@pytest.mark.parametrize("drift", [0.0, 0.005, 0.05])
@pytest.mark.parametrize("rayleigh", [(0.1, 0.1), (0.0, 0.0)])
def test_energy_never_increases_in_free_vibration(mesh, rayleigh, drift):
    """Released from rest under gravity, kinetic + elastic + gravity energy only decreases.

    Backward Euler dissipates even without Rayleigh damping (its numerical damping), so
    both runs must be monotone — also with the step matrix kept while the elements turn
    by up to ``drift`` rad (at 0.2 rad the undamped run gains 89 % of its swing). Tolerance:
    1e-9 of the energy's swing, for round-off.
    """
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81), rayleigh=rayleigh, max_rotation_drift=drift)
    energies = [sim.total_energy()]
    for _ in range(150):
        sim.step()
        energies.append(sim.total_energy())
    energies = np.array(energies)
    swing = energies.max() - energies.min()
    assert swing > 0
    assert np.diff(energies).max() <= 1e-9 * swing
    # It oscillated (the tip came back up at least once) rather than creeping down.
    tip = mesh.nodes[:, 0] > 0.2 - 1e-9
    assert sim.positions[tip, 2].mean() < -1e-3


def test_initial_velocity_decays_without_gravity(mesh):
    sim = clamped(mesh, gravity=(0.0, 0.0, 0.0))
    sim.set_state(velocities=np.where(mesh.nodes[:, :1] > 0, [0.0, 0.5, 0.0], 0.0))
    first = sim.total_energy()
    sim.step(200)
    assert sim.total_energy() < 0.05 * first


def test_fixed_nodes_stay_and_time_advances(mesh):
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81), dt=0.005)
    sim.step(10)
    np.testing.assert_array_equal(sim.positions[sim.fixed_nodes], mesh.nodes[sim.fixed_nodes])
    assert sim.time == pytest.approx(0.05)
    sim.reset()
    assert sim.time == 0.0
    np.testing.assert_array_equal(sim.positions, mesh.nodes)
    assert not sim.velocities.any()


def test_driven_base_carries_the_body(mesh):
    """The clamp moved at 0.1 m/s along x for 1 s: the (stiff-enough) body follows."""
    sim = clamped(mesh, gravity=(0.0, 0.0, 0.0))
    base = mesh.nodes[sim.fixed_nodes]
    for k in range(1, 101):
        sim.set_fixed_positions(base + np.array([0.1 * k * sim.dt, 0.0, 0.0]))
        sim.step()
    end = base + np.array([0.1, 0.0, 0.0])
    np.testing.assert_allclose(sim.positions[sim.fixed_nodes], end, atol=1e-15)
    # Tip follows to within 1 mm (axial stiffness is high; damping lags it slightly).
    shift = sim.positions[:, 0] - mesh.nodes[:, 0]
    assert shift == pytest.approx(0.1, abs=1e-3)


def test_static_solution_is_where_the_damped_motion_ends(mesh):
    """A long damped run settles at solve_static's equilibrium (both exact in the limit)."""
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81), rayleigh=(2.0, 0.01))
    sim.step(400)
    dynamic = sim.positions.copy()
    sim.solve_static()
    sag = np.abs(sim.positions - mesh.nodes).max()
    assert np.abs(dynamic - sim.positions).max() < 1e-3 * sag


def test_external_forces_bend_the_beam(mesh):
    sim = clamped(mesh, gravity=(0.0, 0.0, 0.0))
    forces = np.zeros((mesh.n_nodes, 3))
    tip = mesh.nodes[:, 0] > 0.2 - 1e-9
    forces[tip, 1] = 0.01 / tip.sum()
    sim.external_forces = forces
    sim.solve_static()
    # Tip load P: δ = P L³ / (3 E I); coarse tets are stiff, so only the direction and
    # order of magnitude are checked here (the cantilever test checks accuracy).
    expected = 0.01 * 0.2**3 / (3 * MATERIAL.young * 0.02**4 / 12)
    moved = sim.positions[tip, 1].mean() - mesh.nodes[tip, 1].mean()
    assert 0.3 * expected < moved < expected
    with pytest.raises(ValueError, match="finite"):
        sim.external_forces = np.full((mesh.n_nodes, 3), np.nan)


def test_absurdly_soft_material_raises_diverged_and_keeps_finite_state(mesh):
    """E = 1 Pa under gravity with dt = 1 s: the strain explodes, never NaN positions."""
    soft = Material(young=1.0, poisson=0.3, density=1000.0)
    sim = FEMSimulation(mesh, soft, fixed=mesh.nodes[:, 0] < 1e-9, dt=1.0)
    with pytest.raises(SimulationDiverged, match=r"strain of tet \d+"):
        sim.step(50)
    assert np.isfinite(sim.positions).all()


def test_constraint_impulse_and_compliance(mesh):
    """finish_step's impulse p changes velocities by A⁻¹ p; W = H A⁻¹ Hᵀ predicts it."""
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81))
    tip = int(np.argmax(mesh.nodes[:, 0] + mesh.nodes[:, 1] + mesh.nodes[:, 2]))
    H = np.zeros((1, 3 * mesh.n_nodes))
    H[0, 3 * tip + 2] = 1.0  # the tip's z velocity
    system = sim.prepare_step()
    W = system.compliance(H)
    free_v = system.free_velocities[tip, 2]
    # The impulse that makes the tip's z velocity exactly zero at the end of the step.
    impulse = -free_v / W[0, 0]
    sim.finish_step((H.T * impulse).reshape(-1, 3))
    assert W[0, 0] > 0
    assert sim.velocities[tip, 2] == pytest.approx(0.0, abs=1e-12 * abs(free_v))
    response = system.velocity_response(H[0] * impulse)
    assert response[3 * tip + 2] == pytest.approx(-free_v)


def test_reused_factorization_is_refreshed_by_rotation_and_reset(mesh):
    """A kept factorization is rebuilt once the elements turn past the drift, and on reset."""
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81), max_rotation_drift=0.02)
    sim.step(150)
    used = sim.factorizations
    assert 1 < used < 150 / 3
    sim.reset()
    sim.step()
    assert sim.factorizations == used + 1
    with pytest.raises(ValueError, match="max_rotation_drift"):
        clamped(mesh, max_rotation_drift=-0.1)


def test_newton_relinearization_solves_implicit_euler_exactly(mesh):
    """relinearize_step is Newton's model of the implicit Euler step at an iterate: its
    iterations drive the step's residual R(Δv) = M Δv − h (f(x₀ + h v) + m g − α M v −
    β K v), v = v₀ + Δv, toward round-off, where the single linearization of the linearly
    implicit step is far off for a cantilever falling for 0.1 s in one step (measured:
    0.46 N·s, then 3e-4, 1e-4, 2e-6 … 7e-13 after 8 iterations; a node's weight over the
    step is 2e-3 N·s). The corotational K lacks the rotations' derivative, so the
    convergence is linear, not quadratic."""
    h = 0.1
    sim = clamped(mesh, dt=h, rayleigh=(0.1, 0.01))
    free = sim.free_dofs
    masses = np.repeat(sim.masses, 3)[free]
    alpha, beta = sim.rayleigh

    def residual(dv: np.ndarray) -> float:
        x_new, v_new = sim._pending
        v = v_new + dv
        state = sim.elasticity.evaluate(x_new + h * dv)
        K = sim._assembler.assemble(state.rotations)[0]
        forces = (state.forces + sim.masses[:, None] * sim.gravity).ravel()[free]
        r = masses * dv.ravel()[free] - h * (
            forces - alpha * masses * v.ravel()[free] - beta * (K @ v.ravel()[free])
        )
        return float(np.abs(r).max())

    def solve(A, b) -> np.ndarray:
        dv = np.zeros(3 * mesh.n_nodes)
        dv[free] = spla.spsolve(A.tocsc(), b)
        return dv.reshape(-1, 3)

    dv = solve(*sim.linearize_step())
    residuals = [residual(dv)]
    for _ in range(8):
        dv = solve(*sim.relinearize_step(dv))
        residuals.append(residual(dv))
    scale = h * float(np.abs(sim.masses * 9.81).max())  # one step of a node's weight, N·s
    assert residuals[0] > 1e-3 * scale, residuals  # the linear step is not the solution
    assert residuals[-1] < 1e-8 * scale, residuals
    assert residuals[-1] < 1e-5 * residuals[0], residuals
    sim.finish_step(velocity_change=dv)
    assert sim.time == pytest.approx(h)
