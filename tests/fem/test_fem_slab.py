"""Slab meshes with closed cavities, per-element materials, cavity volumes, floor contact."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import Corotational, Material, StiffnessAssembler, TetMesh
from softproxy_bench.backends.fem.cavity import CavitySurface
from softproxy_bench.backends.fem.slab import slab_mesh
from softproxy_bench.tasks.multigait_design import _solid_volume, multigait_design, multigait_scene

DESIGN = multigait_design()


@pytest.fixture(scope="module")
def slab():
    return slab_mesh(DESIGN.body, DESIGN.cavities, resolution=1)


def test_cavities_are_the_design_boxes_closed_inside_the_solid(slab):
    """Each cavity surface encloses exactly its design box (the triangulation conforms)."""
    x = slab.mesh.nodes
    for cavity, faces in zip(DESIGN.cavities, slab.cavity_faces, strict=True):
        assert CavitySurface(faces, slab.mesh.n_nodes).volume(x) == pytest.approx(
            cavity.volume, rel=1e-9
        )
    # Outer surface plus cavities: the solid's volume by the divergence theorem.
    faces = slab.mesh.boundary_faces()
    total = np.einsum("fi,fi->", x[faces[:, 0]], np.cross(x[faces[:, 1]], x[faces[:, 2]])) / 6
    assert total == pytest.approx(slab.mesh.volumes().sum(), rel=1e-9)
    # The footprint's straight edges are meshed; only the leg-spine corners differ.
    assert slab.mesh.volumes().sum() == pytest.approx(
        _solid_volume(DESIGN.body, DESIGN.cavities), rel=0.01
    )


def test_bottom_layer_labels(slab):
    z = slab.mesh.nodes[slab.mesh.tets].mean(axis=1)[:, 2]
    assert np.all(z[slab.bottom] < DESIGN.body.bottom_thickness)
    assert np.all(z[~slab.bottom] > DESIGN.body.bottom_thickness)


def test_cavity_volume_gradient_matches_finite_differences(slab):
    rng = np.random.default_rng(0)
    x = slab.mesh.nodes + 1e-4 * rng.standard_normal(slab.mesh.nodes.shape)
    cavity = CavitySurface(slab.cavity_faces[1], slab.mesh.n_nodes)
    dx = 1e-7 * rng.standard_normal(x.shape)
    central = (cavity.volume(x + dx) - cavity.volume(x - dx)) / 2
    assert (cavity.gradient(x) * dx[cavity.nodes]).sum() == pytest.approx(central, rel=1e-6)


def test_equal_materials_per_element_match_one_material():
    """Labels over two copies of a material give the homogeneous forces and stiffness."""
    mesh = TetMesh.box(size=(0.1, 0.02, 0.02), cells=(4, 2, 2))
    material = Material(young=1e6, poisson=0.45, density=1000.0)
    labels = np.arange(mesh.n_tets) % 2
    one = Corotational(mesh, material)
    two = Corotational(mesh, (material, material), labels)
    rng = np.random.default_rng(1)
    x = mesh.nodes + 1e-3 * rng.standard_normal(mesh.nodes.shape)
    s1, s2 = one.evaluate(x), two.evaluate(x)
    np.testing.assert_allclose(s2.forces, s1.forces, rtol=1e-12, atol=1e-12)
    free = np.ones(3 * mesh.n_nodes, dtype=bool)
    K1 = StiffnessAssembler(one, free).assemble(s1.rotations)[0].toarray()
    K2 = StiffnessAssembler(two, free).assemble(s2.rotations)[0].toarray()
    np.testing.assert_allclose(K2, K1, rtol=1e-10, atol=1e-9 * np.abs(K1).max())
    np.testing.assert_allclose(two.lumped_masses(), one.lumped_masses(), rtol=1e-12)


def test_bimaterial_bar_stretches_as_springs_in_series():
    """A bar half stiff, half soft under end tension: the soft half takes E_s/E_h times the
    strain — checks that each tet uses its own material."""
    mesh = TetMesh.box(size=(0.2, 0.02, 0.02), cells=(8, 2, 2))
    centres = mesh.nodes[mesh.tets].mean(axis=1)
    labels = (centres[:, 0] > 0.1).astype(np.int64)
    soft, hard = Material(1e5, 0.0, 1000.0), Material(1e6, 0.0, 1000.0)
    from softproxy_bench.backends.fem import FEMSimulation

    sim = FEMSimulation(
        mesh, (hard, soft), labels=labels, fixed=mesh.nodes[:, 0] < 1e-9, gravity=(0, 0, 0)
    )
    forces = np.zeros_like(mesh.nodes)
    end = mesh.nodes[:, 0] > 0.2 - 1e-9
    forces[end, 0] = 1.0 / end.sum()  # 1 N
    sim.external_forces = forces
    sim.solve_static()
    x = sim.positions[:, 0] - mesh.nodes[:, 0]
    middle = np.isclose(mesh.nodes[:, 0], 0.1)
    stretch_hard, stretch_soft = x[middle].mean(), x[end].mean() - x[middle].mean()
    assert stretch_soft / stretch_hard == pytest.approx(10.0, rel=0.05)


def test_resting_multigait_carries_its_weight_on_the_floor():
    """At rest on the floor (barrier contact): nodes at most the barrier's gap below the
    floor, the normal impulses carry the weight, the state points stay 0.72 mm above."""
    from softproxy_bench.backends.fem.pneumatic_robot import PneumaticRobot

    sim = PneumaticRobot(DESIGN, multigait_scene(), dt=0.02, resolution=1)
    sim.step(15)
    assert sim.fem.positions[:, 2].min() > -sim.contact.dhat
    weight = DESIGN.mass * 9.81
    assert sim.last_solve.impulses[:, 2].sum() / sim.dt == pytest.approx(weight, rel=1e-3)
    assert sim.skeleton_points()[:, 2] == pytest.approx(0.72e-3, abs=0.05e-3)
    np.testing.assert_allclose(sim.volume_growth(), 0.0, atol=2e-9)
    with pytest.raises(KeyError):
        sim.object_pose("cube")
