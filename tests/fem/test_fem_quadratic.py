"""Quadratic (10-node) corotational tets: element, invariance, patch test, mass, cantilever."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import (
    FEMSimulation,
    Material,
    QuadraticCorotational,
    QuadraticStiffnessAssembler,
    QuadraticTetMesh,
    SimulationDiverged,
    TetMesh,
)
from softproxy_bench.backends.fem.quadratic_element import (
    EDGES,
    GAUSS_POINTS,
    GAUSS_WEIGHTS,
    HRZ_FRACTIONS,
    MASS_DIAGONAL,
    shape_derivatives,
    shape_functions,
)

MATERIAL = Material(young=1e7, poisson=0.3, density=1000.0)
LENGTH, SIDE, G = 0.3, 0.03, 9.81


def rotation(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def force_scale(mesh):
    """|f| a 1 % strain would put on a node: E · 0.01 · (element size)², N."""
    return MATERIAL.young * 0.01 * np.cbrt(mesh.volumes().mean()) ** 2


def reference_rule(n=4):
    """A collapsed Gauss–Legendre product rule on the reference tet (volume 1/6),
    independent of the element's own: x = u, y = v (1 − u), z = w (1 − u)(1 − v), Jacobian
    (1 − u)² (1 − v); n points per axis integrate polynomials of degree 2n − 3 exactly."""
    t, w = np.polynomial.legendre.leggauss(n)
    t, w = 0.5 * (t + 1.0), 0.5 * w
    u, v, s = np.meshgrid(t, t, t, indexing="ij")
    weights = (w[:, None, None] * w[None, :, None] * w[None, None, :]) * (1 - u) ** 2 * (1 - v)
    xyz = np.stack([u, v * (1 - u), s * (1 - u) * (1 - v)], axis=-1).reshape(-1, 3)
    bary = np.concatenate([1.0 - xyz.sum(axis=1, keepdims=True), xyz], axis=1)
    return bary, weights.ravel()


@pytest.fixture(scope="module")
def beam():
    """A coarse P2 beam, its vertices moved at random by up to 1 mm (elements 50 × 30 ×
    30 mm) so that no two elements are alike."""
    box = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(6, 1, 1))
    rng = np.random.default_rng(7)
    linear = TetMesh(box.nodes + rng.uniform(-1e-3, 1e-3, box.nodes.shape), box.tets)
    mesh = QuadraticTetMesh(linear)
    return mesh, QuadraticCorotational(mesh, MATERIAL)


def test_mesh_shares_mid_edge_nodes_and_keeps_the_vertices_first():
    """Box 3 × 2 × 2 cells: the P2 nodes are the grid at half spacing, 7 · 5 · 5, each
    mid-edge node at its edge's midpoint, shared by all the tets around the edge."""
    linear = TetMesh.box(size=(0.3, 0.2, 0.2), cells=(3, 2, 2))
    mesh = QuadraticTetMesh(linear)
    assert mesh.n_nodes == 7 * 5 * 5
    np.testing.assert_array_equal(mesh.nodes[: linear.n_nodes], linear.nodes)
    np.testing.assert_array_equal(mesh.tets[:, :4], linear.tets)
    corners = mesh.nodes[mesh.tets[:, EDGES]]  # (T, 6, 2, 3)
    np.testing.assert_allclose(mesh.nodes[mesh.tets[:, 4:]], corners.mean(axis=2), atol=1e-15)
    # No two nodes coincide: an edge's node is shared, never duplicated.
    rounded = np.round(mesh.nodes / 0.05).astype(int)
    assert len(np.unique(rounded, axis=0)) == mesh.n_nodes
    np.testing.assert_array_equal(np.bincount(mesh.tets.ravel()) > 0, True)


def test_shape_functions_and_gauss_rule():
    """Nₐ(node b) = δₐ_b, Σ Nₐ = 1, ∂N/∂L matches finite differences, and the 4-point rule
    integrates every monomial of degree ≤ 2 exactly (∫ Lᵅ dV = 6 V α! / (|α| + 3)!) but not
    degree 3."""
    nodes = np.concatenate([np.eye(4), np.eye(4)[EDGES].mean(axis=1)])
    np.testing.assert_allclose(shape_functions(nodes), np.eye(10), atol=1e-15)
    rng = np.random.default_rng(0)
    bary = rng.dirichlet(np.ones(4), size=20)
    np.testing.assert_allclose(shape_functions(bary).sum(axis=1), 1.0, rtol=1e-14)
    h = 1e-6
    for k in range(4):
        step = np.zeros(4)
        step[k] = h
        numeric = (shape_functions(bary + step) - shape_functions(bary - step)) / (2 * h)
        np.testing.assert_allclose(shape_derivatives(bary)[:, :, k], numeric, atol=1e-8)
    assert GAUSS_WEIGHTS.sum() == pytest.approx(1.0, rel=1e-15)
    for i in range(4):
        for j in range(4):
            exact = (2.0 if i == j else 1.0) * 6 / 120  # ∫ Lᵢ Lⱼ / V
            assert GAUSS_WEIGHTS @ (GAUSS_POINTS[:, i] * GAUSS_POINTS[:, j]) == pytest.approx(
                exact, rel=1e-14
            )
    assert GAUSS_WEIGHTS @ GAUSS_POINTS[:, 0] ** 3 != pytest.approx(6 * 6 / 720, rel=1e-3)


@pytest.mark.parametrize(
    "axis, angle", [((1, 2, 3), 2.5), ((0, 0, 1), np.pi / 2), ((-1, 1, 0.3), np.pi)]
)
def test_rigid_motion_has_no_elastic_force(beam, axis, angle):
    """x = Q X + t with an oblique finite rotation: zero force, energy and strain.

    Round-off: coordinates of ~1 m on 15 mm node spacings give strains of ~1e-16 · 1 /
    0.015 ≈ 1e-14 (measured 3e-14, forces 4e-12 of a 1 % strain's); the bounds, a strain of
    1e-12 and 1e-11 of that force, are above it and far below a rotation error (a 1e-6 rad
    error is a strain of ~1e-6).
    """
    mesh, elasticity = beam
    Q = rotation(axis, angle)
    state = elasticity.evaluate(mesh.nodes @ Q.T + np.array([0.7, -0.4, 0.2]))
    assert np.abs(state.forces).max() < 1e-11 * force_scale(mesh)
    assert np.abs(state.strains).max() < 1e-12
    assert state.energy < 1e-22
    np.testing.assert_allclose(
        state.rotations, np.broadcast_to(Q, state.rotations.shape), atol=1e-13
    )


def distorted_box() -> QuadraticTetMesh:
    """A 1 × 0.5 × 0.5 m box, 4 × 2 × 2 cells, its interior vertices moved at random by up
    to 10 % of the spacing: irregular elements, as a patch test needs."""
    box = TetMesh.box(size=(1.0, 0.5, 0.5), cells=(4, 2, 2))
    inside = (np.abs(box.nodes - [0.5, 0.25, 0.25]) < [0.49, 0.24, 0.24]).all(axis=1)
    rng = np.random.default_rng(5)
    nodes = box.nodes + inside[:, None] * rng.uniform(-0.025, 0.025, box.nodes.shape)
    return QuadraticTetMesh(TetMesh(nodes, box.tets))


def test_patch_test_reproduces_an_affine_field_exactly():
    """x = A X + t, A a finite stretch-and-shear followed by an oblique rotation.

    P2 spans the affine fields, so F = A at every Gauss point of every (irregular) element:
    one strain everywhere, zero force on every interior node; and with the boundary nodes
    held at the affine field, the static solve puts the interior nodes there (round-off,
    1e-10 of the displacements, against a Newton tolerance that leaves ~1e-6 otherwise).
    """
    mesh = distorted_box()
    stretch = np.eye(3) + np.array([[0.04, 0.01, -0.02], [0.0, -0.01, 0.03], [0.02, 0.0, 0.015]])
    A = rotation((1, -2, 0.5), 0.7) @ stretch
    target = mesh.nodes @ A.T + np.array([0.1, 0.2, -0.3])
    elasticity = QuadraticCorotational(mesh, MATERIAL)
    state = elasticity.evaluate(target)
    np.testing.assert_allclose(
        state.strains, np.broadcast_to(state.strains[0], state.strains.shape), atol=1e-14
    )
    assert np.abs(state.strains[0]).max() > 0.01
    on_face = np.isclose(mesh.nodes, 0.0).any(axis=1) | np.isclose(mesh.nodes, [1, 0.5, 0.5]).any(
        axis=1
    )
    assert (~on_face).sum() > 10
    force = 2 * MATERIAL.young * 0.04 * 0.125**2  # a node's share of the stress, N
    assert np.abs(state.forces[~on_face]).max() < 1e-10 * force
    assert np.abs(state.forces[on_face]).max() > 1e-3 * force
    sim = FEMSimulation(mesh, MATERIAL, fixed=on_face, gravity=(0.0, 0.0, 0.0))
    sim.set_fixed_positions(target[on_face])
    sim.solve_static()
    moved = np.abs(target - mesh.nodes).max()
    np.testing.assert_allclose(sim.positions, target, atol=1e-10 * moved)


def test_forces_are_minus_energy_gradient(beam):
    """Central differences of the energy along a random direction, at a deformed, rotated
    state: error O(|dx|³), so 1e-7 relative is far above round-off and far below a bug."""
    mesh, elasticity = beam
    rng = np.random.default_rng(1)
    x = (mesh.nodes + 5e-4 * rng.standard_normal(mesh.nodes.shape)) @ rotation((1, 0, 1), 0.8).T
    dx = 1e-8 * rng.standard_normal(x.shape)
    slope = (elasticity.evaluate(x + dx).energy - elasticity.evaluate(x - dx).energy) / 2
    assert slope == pytest.approx(-(elasticity.evaluate(x).forces * dx).sum(), rel=1e-7)


def test_exact_tangent_matches_finite_differences(beam):
    mesh, elasticity = beam
    rng = np.random.default_rng(2)
    x = (mesh.nodes + 5e-4 * rng.standard_normal(mesh.nodes.shape)) @ rotation((0, 1, 1), 1.1).T
    dx = 1e-8 * rng.standard_normal(x.shape)
    numeric = (elasticity.evaluate(x + dx).forces - elasticity.evaluate(x - dx).forces) / 2
    analytic = elasticity.force_differential(elasticity.evaluate(x), dx)
    assert np.abs(analytic - numeric).max() < 1e-6 * np.abs(numeric).max()


@pytest.mark.parametrize("layered", [False, True])
def test_assembled_stiffness_is_symmetric_and_the_rest_tangent(beam, layered):
    """At rest (R = I) K is the exact derivative of f, symmetric, with the 6 rigid modes in
    its null space — for one material and for two (per-element Lamé parameters)."""
    mesh, _ = beam
    labels = (mesh.nodes[mesh.tets].mean(axis=1)[:, 0] > LENGTH / 2).astype(np.int64)
    soft = Material(young=2e6, poisson=0.45, density=1200.0)
    elasticity = (
        QuadraticCorotational(mesh, (MATERIAL, soft), labels)
        if layered
        else QuadraticCorotational(mesh, MATERIAL)
    )
    free = np.ones(3 * mesh.n_nodes, dtype=bool)
    K, _ = QuadraticStiffnessAssembler(elasticity, free).assemble(
        elasticity.evaluate(mesh.nodes).rotations
    )
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()
    rng = np.random.default_rng(3)
    dx = 1e-9 * rng.standard_normal(mesh.nodes.shape)
    df = (
        elasticity.evaluate(mesh.nodes + dx).forces - elasticity.evaluate(mesh.nodes - dx).forces
    ) / 2
    assert np.abs(df.ravel() + K @ dx.ravel()).max() < 1e-6 * np.abs(df).max()
    X = mesh.nodes - mesh.nodes.mean(axis=0)
    modes = [np.tile(e, (mesh.n_nodes, 1)) for e in np.eye(3)]
    modes += [np.cross(e, X) for e in np.eye(3)]
    for mode in modes:
        assert np.abs(K @ mode.ravel()).max() < 1e-9 * abs(K).max() * np.abs(mode).max()
    # 3N − 6 positive eigenvalues: the exact stiffness of P2 has no zero-energy mode.
    eigenvalues = np.linalg.eigvalsh(K.toarray())
    assert (eigenvalues[6:] > 1e-8 * eigenvalues[-1]).all()


def test_hrz_lumped_mass_is_positive_and_the_scaled_consistent_diagonal():
    """The consistent P2 mass ∫ Nₐ N_b dV, integrated by an independent rule, has negative
    row sums at the vertices (−V/20: row-sum lumping fails); HRZ — its diagonal scaled to
    the element mass — is what the element lumps, all positive, summing to ρ V."""
    bary, weights = reference_rule()
    N = shape_functions(bary)
    consistent = 6.0 * np.einsum("p,pa,pb->ab", weights, N, N)  # / V
    assert consistent.sum() == pytest.approx(1.0, rel=1e-13)
    np.testing.assert_allclose(consistent.sum(axis=1)[:4], -1 / 20, rtol=1e-12)
    np.testing.assert_allclose(np.diag(consistent), MASS_DIAGONAL, rtol=1e-12)
    np.testing.assert_allclose(
        HRZ_FRACTIONS, np.diag(consistent) / np.trace(consistent), rtol=1e-12
    )
    mesh = distorted_box()
    labels = (mesh.nodes[mesh.tets].mean(axis=1)[:, 2] > 0.25).astype(np.int64)
    light = Material(young=1e6, poisson=0.3, density=300.0)
    masses = QuadraticCorotational(mesh, (MATERIAL, light), labels).lumped_masses()
    assert masses.min() > 0
    expected = (np.array([1000.0, 300.0])[labels] * mesh.volumes()).sum()
    assert masses.sum() == pytest.approx(expected, rel=1e-13)
    assert mesh.volumes().sum() == pytest.approx(0.25, rel=1e-13)  # interior nodes moved


def timoshenko_tip(material: Material) -> float:
    """Tip deflection of the cantilever under its weight q = ρ g A (N/m), Timoshenko beam
    theory: δ = q L⁴ / (8 E I) + q L² / (2 κ G A), I = a⁴/12, A = a², G = E / (2 (1 + ν)),
    κ = 5/6 for a rectangle (Timoshenko & Gere, *Mechanics of Materials*; Timoshenko &
    Goodier, *Theory of Elasticity*, the cantilever under uniform load), m."""
    area, inertia = SIDE**2, SIDE**4 / 12
    q = material.density * G * area
    shear = material.young / (2 * (1 + material.poisson))
    return q * LENGTH**4 / (8 * material.young * inertia) + q * LENGTH**2 / (
        2 * 5 / 6 * shear * area
    )


def axis_tip_sag(mesh: TetMesh | QuadraticTetMesh, material: Material) -> float:
    """Static sag, m, of the beam's axis at the tip (the node at x = L, y = z = a/2),
    clamped at x = 0 (every node there fixed), under gravity −z."""
    sim = FEMSimulation(mesh, material, fixed=mesh.nodes[:, 0] < 1e-9, gravity=(0, 0, -G))
    sim.solve_static()
    distance = np.linalg.norm(mesh.nodes - [LENGTH, SIDE / 2, SIDE / 2], axis=1)
    tip = int(np.argmin(distance))
    assert distance[tip] < 1e-12
    return float(mesh.nodes[tip, 2] - sim.positions[tip, 2])


COARSE = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(20, 2, 2))


def test_coarse_p2_cantilever_matches_timoshenko():
    """20 × 2 × 2 cells (1 025 P2 nodes), ν = 0: within 0.5 % of Timoshenko (measured
    −0.15 %, the geometric nonlinearity of a δ/L = 4.4 % sag: −0.000 % at a thousandth of
    the load). P1 on these cells is 42 % too stiff, E × 1.03 makes P2 3 % too stiff.

    ν = 0 because a clamp that holds every node of the x = 0 face also stops the Poisson
    contraction of the root's fibres — a 3D effect beam theory leaves out: at ν = 0.3 the
    converged 3D sag is ~1 % below Timoshenko (next test).
    """
    material = Material(young=1e7, poisson=0.0, density=1000.0)
    sag = axis_tip_sag(QuadraticTetMesh(COARSE), material)
    assert sag == pytest.approx(timoshenko_tip(material), rel=5e-3)


def test_p2_cantilever_at_poisson_0_3_beats_p1_on_as_many_nodes():
    """The suite's beam (ν = 0.3), 1 025 nodes either way: P2 on 20 × 2 × 2 cells within 2 %
    of Timoshenko (measured −1.54 %: the clamp's restraint of the Poisson contraction
    −0.9 %, geometric nonlinearity −0.15 %, the mesh the rest), P1 on 40 × 4 × 4 cells
    (measured −15 %) more than 5 times as far."""
    reference = timoshenko_tip(MATERIAL)
    p2 = axis_tip_sag(QuadraticTetMesh(COARSE), MATERIAL) / reference - 1
    p1 = axis_tip_sag(TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=(40, 4, 4)), MATERIAL)
    assert abs(p2) < 0.02
    assert abs(p1 / reference - 1) > 5 * abs(p2)


@pytest.fixture(scope="module")
def small_beam():
    return QuadraticTetMesh(TetMesh.box(size=(0.2, 0.02, 0.02), cells=(10, 1, 1)))


def test_p2_dynamics_dissipates_and_settles_at_the_static_solution(small_beam):
    """Released under gravity: the total energy never increases (backward Euler and
    Rayleigh damping dissipate; 1e-9 of its swing for round-off), the factorization is kept
    while the Gauss points turn less than the drift, and the damped motion ends where
    solve_static puts the beam."""
    mesh = small_beam
    soft = Material(young=1e6, poisson=0.3, density=1000.0)
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, soft, fixed=fixed, rayleigh=(2.0, 0.01), max_rotation_drift=0.005)
    energies = [sim.total_energy()]
    for _ in range(300):
        sim.step()
        energies.append(sim.total_energy())
    energies = np.array(energies)
    swing = energies.max() - energies.min()
    assert swing > 0
    assert np.diff(energies).max() <= 1e-9 * swing
    assert 1 < sim.factorizations < 300 / 2
    np.testing.assert_array_equal(sim.positions[fixed], mesh.nodes[fixed])
    dynamic = sim.positions.copy()
    sim.solve_static()
    sag = np.abs(sim.positions - mesh.nodes).max()
    assert sag > 1e-3
    assert np.abs(dynamic - sim.positions).max() < 1e-3 * sag


def test_p2_simulation_guards(small_beam):
    """volume_groups are refused on P2; a diverging P2 step names a tet that exists."""
    mesh = small_beam
    with pytest.raises(ValueError, match="volume_groups"):
        FEMSimulation(mesh, MATERIAL, volume_groups=np.arange(6)[:, None])
    soft = Material(young=1.0, poisson=0.3, density=1000.0)
    sim = FEMSimulation(mesh, soft, fixed=mesh.nodes[:, 0] < 1e-9, dt=1.0)
    with pytest.raises(SimulationDiverged, match=r"strain of tet \d+") as error:
        sim.step(50)
    tet = int(str(error.value).split("strain of tet ")[1].split()[0])
    assert 0 <= tet < mesh.n_tets
    assert np.isfinite(sim.positions).all()
