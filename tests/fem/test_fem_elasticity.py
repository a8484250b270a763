"""Corotational elasticity: rigid-motion invariance, consistency, patch test."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import Corotational, Material, StiffnessAssembler, TetMesh
from softproxy_bench.backends.fem.elasticity import polar_rotations

MATERIAL = Material(young=1e7, poisson=0.3, density=1000.0)


def rotation(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def cells_of(mesh: TetMesh) -> np.ndarray:
    """(cells, 6) the tets of each hexahedron of a ``TetMesh.box`` (listed per diagonal
    path, cell-minor)."""
    return np.arange(mesh.n_tets).reshape(6, -1).T


@pytest.fixture(scope="module", params=["per tet", "per cell"])
def beam(request):
    """A beam, its volumetric strain per tet or shared by each cell's six tets."""
    mesh = TetMesh.box(size=(0.3, 0.03, 0.03), cells=(10, 2, 2))
    groups = cells_of(mesh) if request.param == "per cell" else None
    return mesh, Corotational(mesh, MATERIAL, volume_groups=groups)


def force_scale(mesh):
    """|f| a 1 % strain would put on a node: E · 0.01 · (element size)², N."""
    return MATERIAL.young * 0.01 * np.cbrt(mesh.volumes().mean()) ** 2


@pytest.mark.parametrize(
    "axis, angle", [((0, 0, 1), np.pi / 2), ((1, 2, 3), 2.5), ((0, 1, 0), np.pi)]
)
def test_rigid_motion_has_no_elastic_force(beam, axis, angle):
    """x = Q X + t: zero force and energy, up to round-off.

    Coordinates up to ~3.6 m on 15 mm elements carry a round-off strain of ~1e-16 · 3.6 /
    0.015 ≈ 3e-14; the bound, 1e-9 of a 1 % strain's force (a strain of 1e-11), is above
    that and far below a real rotation error (a 1e-6 rad error costs a strain ~1e-6).
    """
    mesh, elasticity = beam
    Q = rotation(axis, angle)
    state = elasticity.evaluate(mesh.nodes @ Q.T + np.array([0.5, -2.0, 3.0]))
    assert np.abs(state.forces).max() < 1e-9 * force_scale(mesh)
    assert state.energy < 1e-20
    np.testing.assert_allclose(
        state.rotations, np.broadcast_to(Q, state.rotations.shape), atol=1e-12
    )


def test_polar_rotations_match_svd():
    rng = np.random.default_rng(0)
    F = np.eye(3) + 0.3 * rng.standard_normal((500, 3, 3))
    F[np.linalg.det(F) < 0, :, 0] *= -1  # keep det > 0 here; inversion is tested below
    U, _, Vt = np.linalg.svd(F)
    np.testing.assert_allclose(polar_rotations(F), U @ Vt, atol=1e-12)


def test_polar_rotations_of_inverted_elements_are_proper():
    F = np.diag([1.0, 1.0, -0.5])[None] @ rotation((1, 1, 0), 0.3)[None]
    R = polar_rotations(F)
    assert np.linalg.det(R[0]) == pytest.approx(1.0)


def test_forces_are_minus_energy_gradient(beam):
    mesh, elasticity = beam
    rng = np.random.default_rng(1)
    x = (mesh.nodes + 3e-3 * rng.standard_normal(mesh.nodes.shape)) @ rotation((1, 0, 1), 0.8).T
    dx = 1e-8 * rng.standard_normal(x.shape)
    slope = (elasticity.evaluate(x + dx).energy - elasticity.evaluate(x - dx).energy) / 2
    # Central difference: error O(|dx|³) — 1e-7 relative is far above round-off, far below bugs.
    assert slope == pytest.approx(-(elasticity.evaluate(x).forces * dx).sum(), rel=1e-6)


def test_exact_tangent_matches_finite_differences(beam):
    mesh, elasticity = beam
    rng = np.random.default_rng(2)
    x = (mesh.nodes + 3e-3 * rng.standard_normal(mesh.nodes.shape)) @ rotation((0, 1, 1), 1.1).T
    dx = 1e-7 * rng.standard_normal(x.shape)
    numeric = (elasticity.evaluate(x + dx).forces - elasticity.evaluate(x - dx).forces) / 2
    analytic = elasticity.force_differential(elasticity.evaluate(x), dx)
    assert np.abs(analytic - numeric).max() < 1e-6 * np.abs(numeric).max()


def test_assembled_stiffness_is_symmetric_and_the_rest_tangent(beam):
    """At rest (R = I) the corotational K is the linear stiffness: exact derivative of f."""
    mesh, elasticity = beam
    free = np.ones(3 * mesh.n_nodes, dtype=bool)
    K, _ = StiffnessAssembler(elasticity, free).assemble(elasticity.evaluate(mesh.nodes).rotations)
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()
    rng = np.random.default_rng(3)
    dx = 1e-9 * rng.standard_normal(mesh.nodes.shape)
    df = (
        elasticity.evaluate(mesh.nodes + dx).forces - elasticity.evaluate(mesh.nodes - dx).forces
    ) / 2
    assert np.abs(df.ravel() + K @ dx.ravel()).max() < 1e-6 * np.abs(df).max()
    # Six rigid modes (3 translations, 3 infinitesimal rotations) in the null space.
    X = mesh.nodes - mesh.nodes.mean(axis=0)
    modes = [np.tile(e, (mesh.n_nodes, 1)) for e in np.eye(3)]
    modes += [np.cross(e, X) for e in np.eye(3)]
    for mode in modes:
        assert np.abs(K @ mode.ravel()).max() < 1e-9 * abs(K).max() * np.abs(mode).max()


@pytest.mark.parametrize("grouped", [False, True])
def test_uniform_stretch_patch_test(grouped):
    """A homogeneous strain gives exact Hooke stress in every tet, zero interior forces.

    Linear tets reproduce any affine field exactly, so uniaxial stretch ε along x gives
    σ_xx = E ε when the lateral contraction is −ν ε (free sides), everywhere — with a
    shared volumetric strain too (every tet's is the same).
    """
    mesh = TetMesh.box(size=(1.0, 0.5, 0.5), cells=(4, 2, 2))
    elasticity = Corotational(mesh, MATERIAL, volume_groups=cells_of(mesh) if grouped else None)
    eps = 1e-4
    stretch = np.diag([1 + eps, 1 - MATERIAL.poisson * eps, 1 - MATERIAL.poisson * eps])
    state = elasticity.evaluate(mesh.nodes @ stretch.T)
    strains = state.strains
    np.testing.assert_allclose(strains[:, 0, 0], eps, rtol=1e-8)
    interior = np.flatnonzero(
        (np.abs(mesh.nodes - [0.5, 0.25, 0.25]) < [0.49, 0.24, 0.24]).all(axis=1)
    )
    assert interior.size > 0
    assert np.abs(state.forces[interior]).max() < 1e-9 * force_scale(mesh)
    # Energy = ½ E ε² V (uniaxial stress).
    assert state.energy == pytest.approx(0.5 * MATERIAL.young * eps**2 * 0.25, rel=1e-6)


def test_lumped_masses_sum_to_body_mass(beam):
    _, elasticity = beam
    assert elasticity.lumped_masses().sum() == pytest.approx(1000.0 * 0.3 * 0.03 * 0.03, rel=1e-12)


def test_single_tet_groups_are_plain_tets():
    """A group of one tet is that tet: same forces, energy and stiffness to round-off."""
    mesh = TetMesh.box(size=(0.3, 0.03, 0.03), cells=(6, 2, 2))
    plain = Corotational(mesh, MATERIAL)
    single = Corotational(mesh, MATERIAL, volume_groups=np.arange(mesh.n_tets)[:, None])
    rng = np.random.default_rng(4)
    x = (mesh.nodes + 3e-3 * rng.standard_normal(mesh.nodes.shape)) @ rotation((1, 1, 0), 0.4).T
    a, b = plain.evaluate(x), single.evaluate(x)
    np.testing.assert_allclose(b.forces, a.forces, atol=1e-12 * np.abs(a.forces).max())
    assert b.energy == pytest.approx(a.energy, rel=1e-12)
    free = np.ones(3 * mesh.n_nodes, dtype=bool)
    Ka, _ = StiffnessAssembler(plain, free).assemble(a.rotations)
    Kb, _ = StiffnessAssembler(single, free).assemble(b.rotations)
    assert abs(Ka - Kb).max() < 1e-12 * abs(Ka).max()


def test_bad_volume_groups_are_refused():
    mesh = TetMesh.box(size=(0.3, 0.03, 0.03), cells=(2, 1, 1))
    with pytest.raises(ValueError, match="more than one group"):
        Corotational(mesh, MATERIAL, volume_groups=np.array([[0, 1], [1, 2]]))
    with pytest.raises(ValueError, match="indices"):
        Corotational(mesh, MATERIAL, volume_groups=np.array([[0, mesh.n_tets]]))
    soft = Material(young=1e5, poisson=0.3, density=1000.0)
    labels = np.zeros(mesh.n_tets, dtype=np.int64)
    labels[1] = 1
    with pytest.raises(ValueError, match="one λ"):
        Corotational(mesh, (MATERIAL, soft), labels, volume_groups=np.array([[0, 1]]))
