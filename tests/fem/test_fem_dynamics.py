"""Implicit-Euler dynamics: energy, fixed and driven nodes, divergence, constraint hooks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from softproxy_bench.backends.fem import (
    FEMSimulation,
    Material,
    QuadraticTetMesh,
    SimulationDiverged,
    TetMesh,
)

MATERIAL = Material(young=1e6, poisson=0.3, density=1000.0)
LENGTH, SIDE = 0.2, 0.02
AREA, INERTIA = SIDE**2, SIDE**4 / 12
# Euler–Bernoulli's first cantilever mode, f₁ = (1.8751²/2π) √(EI/(ρAL⁴)) (Timoshenko,
# *Vibration Problems in Engineering*; 1.8751 the first root of cos x cosh x = −1): 2.554 Hz.
EULER_BERNOULLI_F1 = (
    1.8751**2
    / (2 * np.pi)
    * np.sqrt(MATERIAL.young * INERTIA / (MATERIAL.density * AREA * LENGTH**4))
)


@pytest.fixture(scope="module")
def mesh():
    return TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))


def clamped(mesh, **kwargs) -> FEMSimulation:
    return FEMSimulation(mesh, MATERIAL, fixed=mesh.nodes[:, 0] < 1e-9, **kwargs)


def tip_nodes(mesh) -> np.ndarray:
    return mesh.nodes[:, 0] > LENGTH - 1e-9


def first_mode(mesh) -> float:
    """ω₁, rad/s: the lowest root of K φ = ω² M φ on the free DOFs, K the stiffness at rest
    and M the lumped mass (with h = 1 and no damping the step matrix is A = M + K)."""
    sim = clamped(mesh, gravity=(0.0, 0.0, 0.0), dt=1.0, rayleigh=(0.0, 0.0))
    A = sim.begin_step(solve=False).matrix
    M = sp.diags(np.repeat(sim.masses, 3)[sim.free_dofs]).tocsc()
    (squared,) = spla.eigsh((A - M).tocsc(), k=1, M=M, sigma=0.0, return_eigenvectors=False)
    return float(np.sqrt(squared))


def crossings(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Times, s, where ``values`` changes sign, linearly interpolated."""
    k = np.flatnonzero(np.sign(values[1:]) != np.sign(values[:-1]))
    return times[k] - values[k] * (times[k + 1] - times[k]) / (values[k + 1] - values[k])


def backward_euler_period(omega: float, h: float) -> float:
    """The period, s, at which implicit Euler rings an undamped mode ω (rad/s): its step
    multiplies the mode by 1/(1 − iωh), turning it by atan(ωh) rather than ωh."""
    return 2 * np.pi * h / np.arctan(omega * h)


@pytest.fixture(scope="module")
def omega(mesh) -> float:
    return first_mode(mesh)


@pytest.mark.parametrize("drift", [0.0, 0.005, 0.05])
@pytest.mark.parametrize("rayleigh", [(0.1, 0.1), (0.0, 0.0)])
def test_energy_never_increases_in_free_vibration(mesh, omega, rayleigh, drift):
    """Released from rest under gravity, kinetic + elastic + gravity energy only decreases.

    Backward Euler dissipates even without Rayleigh damping (its numerical damping), so
    both runs must be monotone — also with the step matrix kept while the elements turn
    by up to ``drift`` rad (at 0.2 rad the undamped run gains 89 % of its swing). Tolerance:
    1e-9 of the energy's swing, for round-off.

    Undamped, the tip swings through its static equilibrium and back (10 crossings in
    1.5 s) at the first bending mode's period as implicit Euler rings it, within 3 %
    (measured −1.7 to −1.9 %: the swing, 12 % of the length, stiffens the beam). With
    (α, β) = (0.1 1/s, 0.1 s) that mode's damping ratio α/(2ω₁) + βω₁/2 is 1.03: it creeps
    down without overshooting (by more than 1e-6 of the sag; measured: it stays above).
    """
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81), rayleigh=rayleigh, max_rotation_drift=drift)
    tip = tip_nodes(mesh)
    heights, energies = [sim.positions[tip, 2].mean()], [sim.total_energy()]
    for _ in range(150):
        sim.step()
        heights.append(sim.positions[tip, 2].mean())
        energies.append(sim.total_energy())
    energies = np.array(energies)
    swing = energies.max() - energies.min()
    assert swing > 0
    assert np.diff(energies).max() <= 1e-9 * swing
    rest = clamped(mesh, gravity=(0.0, 0.0, -9.81))
    rest.solve_static(tol=1e-10)
    equilibrium = rest.positions[tip, 2].mean()
    deviation = np.array(heights) - equilibrium
    times = sim.dt * np.arange(len(deviation))
    if rayleigh == (0.0, 0.0):
        zeros = crossings(times, deviation)
        assert len(zeros) >= 8
        period = 2 * np.diff(zeros).mean()
        assert period == pytest.approx(backward_euler_period(omega, sim.dt), rel=0.03)
    else:
        alpha, beta = rayleigh
        assert alpha / (2 * omega) + beta * omega / 2 > 1.0  # overdamped
        assert deviation.min() > -1e-6 * abs(equilibrium)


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


def test_external_tip_load_bends_the_beam_as_timoshenko(mesh):
    """A tip load P = 0.01 N (spread over the tip face's nodes), no gravity.

    A damped run under it (4 s; ζ₁ = α/(2ω₁) + βω₁/2 = 0.15, 0.25 with the scheme's ωh/2)
    ends at solve_static's answer to 1e-7 of the deflection (measured 9e-10: the slowest
    mode decays as e^(−0.25 ω₁ t) ≈ 1e-9), where a 0.1 % error in the step's applied
    forces is 1e-3. That
    answer against Timoshenko's δ = PL³/(3EI) + PL/(κGA), κ = 5/6 (2.016 mm): P2 on the
    same cells within 1.5 % below it (measured −1.09 %; on 10, 20, 40 cells along −2.43,
    −1.09, −0.78 %, approaching the 3-D limit, −0.7 %, from below); linear tets lock, more
    than 10 times as far below (measured −39.6 %; −15.0 % on twice the cells).
    """
    tip = tip_nodes(mesh)
    forces = np.zeros((mesh.n_nodes, 3))
    forces[tip, 1] = 0.01 / tip.sum()
    static = clamped(mesh, gravity=(0.0, 0.0, 0.0))
    static.external_forces = forces
    static.solve_static(tol=1e-10)
    dynamic = clamped(mesh, gravity=(0.0, 0.0, 0.0), rayleigh=(2.0, 0.01))
    dynamic.external_forces = forces
    dynamic.step(400)
    deflection = np.abs(static.positions - mesh.nodes).max()
    assert np.abs(dynamic.positions - static.positions).max() < 1e-7 * deflection

    shear_modulus = MATERIAL.young / (2 * (1 + MATERIAL.poisson))
    expected = 0.01 * LENGTH**3 / (3 * MATERIAL.young * INERTIA) + 0.01 * LENGTH / (
        5 / 6 * shear_modulus * AREA
    )
    quadratic = QuadraticTetMesh(mesh)
    tip2 = tip_nodes(quadratic)
    p2 = clamped(quadratic, gravity=(0.0, 0.0, 0.0))
    p2_forces = np.zeros((quadratic.n_nodes, 3))
    p2_forces[tip2, 1] = 0.01 / tip2.sum()
    p2.external_forces = p2_forces
    p2.solve_static(tol=1e-10)
    p2_error = (p2.positions[tip2, 1] - quadratic.nodes[tip2, 1]).mean() / expected - 1
    p1_error = (static.positions[tip, 1] - mesh.nodes[tip, 1]).mean() / expected - 1
    assert -0.015 < p2_error < 0.0, p2_error
    assert p1_error < 10 * p2_error, p1_error
    with pytest.raises(ValueError, match="finite"):
        static.external_forces = np.full((mesh.n_nodes, 3), np.nan)


@pytest.mark.parametrize("quadratic", [False, True], ids=["P1", "P2"])
def test_free_vibration_rings_at_the_first_bending_mode(quadratic):
    """Bent by a tip load (z, 0.1–0.2 mm: linear) and released without gravity or Rayleigh
    damping (h = 5 ms, 20 × 2 × 2 cells), the tip crosses zero at the first mode of
    K φ = ω² M φ as implicit Euler rings it: the step multiplies a mode by 1/(1 − iωh),
    turning it by atan(ωh) instead of ωh, which lengthens the period by 0.35 % (P1,
    ωh = 0.102) and 0.21 % (P2, ωh = 0.080) — the measured periods are within 3e-6 of that,
    asserted to 1e-4 (the 0.1 % swing's nonlinearity and the interpolated crossings are
    far smaller). The first half-period, which the higher modes (damped away by the
    scheme within it) still perturb, is left out."""
    box = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))
    beam = QuadraticTetMesh(box) if quadratic else box
    omega = first_mode(beam)
    sim = clamped(beam, gravity=(0.0, 0.0, 0.0), dt=0.005, rayleigh=(0.0, 0.0))
    tip = tip_nodes(beam)
    forces = np.zeros((beam.n_nodes, 3))
    forces[tip, 2] = 1e-3 / tip.sum()
    sim.external_forces = forces
    sim.solve_static(tol=1e-10)
    sim.external_forces = np.zeros_like(forces)
    heights = [sim.positions[tip, 2].mean()]
    for _ in range(round(3.2 * 2 * np.pi / omega / sim.dt)):
        sim.step()
        heights.append(sim.positions[tip, 2].mean())
    times = sim.dt * np.arange(len(heights))
    zeros = crossings(times, np.array(heights) - beam.nodes[tip, 2].mean())
    assert len(zeros) >= 6
    period = 2 * np.diff(zeros[1:]).mean()
    assert period == pytest.approx(backward_euler_period(omega, sim.dt), rel=1e-4)


def test_first_bending_mode_converges_to_euler_bernoulli():
    """f₁ of the model's eigenproblem against Euler–Bernoulli's 2.554 Hz: linear tets lock,
    too high and falling with refinement (measured +27.5 % on 20 × 2 × 2 cells, +7.7 % on
    40 × 4 × 4); P2 on 20 × 2 × 2 cells within 0.5 % (measured −0.12 %; on 10, 20, 40
    cells along +0.57, −0.12, −0.29 %: the shear and rotary inertia that EB leaves out
    lower the 3-D beam's f₁ by a few tenths of a percent at L/a = 10)."""
    frequencies = {
        cells: first_mode(TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=cells)) / (2 * np.pi)
        for cells in [(20, 2, 2), (40, 4, 4)]
    }
    assert frequencies[(20, 2, 2)] > frequencies[(40, 4, 4)] > EULER_BERNOULLI_F1
    box = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))
    p2 = first_mode(QuadraticTetMesh(box)) / (2 * np.pi)
    assert p2 == pytest.approx(EULER_BERNOULLI_F1, rel=5e-3)


def test_absurdly_soft_material_raises_diverged_and_keeps_finite_state(mesh):
    """E = 1 Pa under gravity with dt = 1 s: the strain explodes, never NaN positions."""
    soft = Material(young=1.0, poisson=0.3, density=1000.0)
    sim = FEMSimulation(mesh, soft, fixed=mesh.nodes[:, 0] < 1e-9, dt=1.0)
    with pytest.raises(SimulationDiverged, match=r"strain of tet \d+"):
        sim.step(50)
    assert np.isfinite(sim.positions).all()


def test_constraint_impulse_and_compliance(mesh):
    """commit's impulse p changes velocities by A⁻¹ p; W = H A⁻¹ Hᵀ predicts it."""
    sim = clamped(mesh, gravity=(0.0, 0.0, -9.81))
    tip = int(np.argmax(mesh.nodes[:, 0] + mesh.nodes[:, 1] + mesh.nodes[:, 2]))
    H = np.zeros((1, 3 * mesh.n_nodes))
    H[0, 3 * tip + 2] = 1.0  # the tip's z velocity
    system = sim.begin_step()
    W = system.compliance(H)
    free_v = system.free_velocities[tip, 2]
    # The impulse that makes the tip's z velocity exactly zero at the end of the step.
    impulse = -free_v / W[0, 0]
    system.commit((H.T * impulse).reshape(-1, 3))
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
    """relinearize is Newton's model of the implicit Euler step at an iterate: its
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
        x_new, v_new = step.free_positions, step.free_velocities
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

    step = sim.begin_step(solve=False)
    dv = solve(step.matrix, step.rhs)
    residuals = [residual(dv)]
    for _ in range(8):
        dv = solve(*step.relinearize(dv))
        residuals.append(residual(dv))
    scale = h * float(np.abs(sim.masses * 9.81).max())  # one step of a node's weight, N·s
    assert residuals[0] > 1e-3 * scale, residuals  # the linear step is not the solution
    assert residuals[-1] < 1e-8 * scale, residuals
    assert residuals[-1] < 1e-5 * residuals[0], residuals
    step.commit(velocity_change=dv)
    assert sim.time == pytest.approx(h)
