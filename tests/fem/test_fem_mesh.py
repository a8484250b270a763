"""TetMesh: validation, generators and point location."""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import TetMesh


def test_box_fills_its_volume_with_positive_tets():
    mesh = TetMesh.box(size=(0.3, 0.03, 0.02), cells=(6, 3, 2), origin=(1.0, 0.0, -0.01))
    assert mesh.n_nodes == 7 * 4 * 3
    assert mesh.n_tets == 6 * 6 * 3 * 2
    assert (mesh.volumes() > 0).all()
    # Exact partition of the box: the volumes add up to round-off.
    assert mesh.volumes().sum() == pytest.approx(0.3 * 0.03 * 0.02, rel=1e-12)
    np.testing.assert_allclose(mesh.nodes.min(axis=0), [1.0, 0.0, -0.01])
    np.testing.assert_allclose(mesh.nodes.max(axis=0), [1.3, 0.03, 0.01])


def test_box_is_conforming():
    """Every interior face is shared by exactly two tets: the surface is the box's only.

    A non-conforming split (cells disagreeing on a face diagonal) would leave interior
    faces used once and show up here as extra boundary triangles.
    """
    cells = (4, 3, 2)
    mesh = TetMesh.box(size=(1.0, 1.0, 1.0), cells=cells)
    nx, ny, nz = cells
    assert len(mesh.boundary_faces()) == 4 * (nx * ny + ny * nz + nx * nz)


def test_boundary_faces_are_oriented_outward():
    """Divergence theorem on the boundary: (1/6) Σ x_a · (x_b × x_c) is +V for faces
    oriented outward (counter-clockwise seen from outside), −V for inward ones."""
    mesh = TetMesh.box(size=(1.0, 2.0, 0.5), cells=(3, 2, 2), origin=(-0.3, 0.2, 0.1))
    faces, x = mesh.boundary_faces(), mesh.nodes
    volume = np.einsum("fi,fi->", x[faces[:, 0]], np.cross(x[faces[:, 1]], x[faces[:, 2]])) / 6
    assert volume == pytest.approx(1.0, rel=1e-12)


def test_rejects_inverted_tet_naming_it():
    mesh = TetMesh.box(size=(1.0, 1.0, 1.0), cells=(2, 1, 1))
    tets = mesh.tets.copy()
    tets[5, [2, 3]] = tets[5, [3, 2]]
    with pytest.raises(ValueError, match=r"tet 5 .* inverted: signed volume -"):
        TetMesh(mesh.nodes, tets)


def test_rejects_degenerate_tet_naming_it():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [0, 1, 4, 2]])  # the second one is flat (z = 0)
    with pytest.raises(ValueError, match=r"tet 1 .* degenerate: signed volume 0"):
        TetMesh(nodes, tets)


def test_rejects_bad_indices_and_shapes():
    nodes = np.eye(4, 3)
    with pytest.raises(ValueError, match="outside"):
        TetMesh(nodes, [[0, 1, 2, 4]])
    with pytest.raises(ValueError, match=r"\(T >= 1, 4\)"):
        TetMesh(nodes, [[0, 1, 2]])


def test_trunk_cylinder_node_count_and_refinement():
    mesh = TetMesh.tapered_cylinder(0.195, 0.013, 0.005)
    assert 700 <= mesh.n_nodes <= 900
    # Doubling the resolution doubles the nodes per dimension: ~8× the nodes.
    fine = TetMesh.tapered_cylinder(0.195, 0.013, 0.005, resolution=6)
    assert 6.0 <= fine.n_nodes / mesh.n_nodes <= 8.0
    for m in (mesh, fine):
        np.testing.assert_allclose(m.nodes[:, 0].min(), 0.0, atol=1e-15)
        np.testing.assert_allclose(m.nodes[:, 0].max(), 0.195)
        radius = np.hypot(m.nodes[:, 1], m.nodes[:, 2])
        expected = 0.013 + (0.005 - 0.013) * m.nodes[:, 0] / 0.195
        assert (radius <= expected * (1 + 1e-12)).all()
    # The polygonal sections are inscribed in the circles: the volume falls short of the
    # cone's by the polygon's area deficit, 1 − n·sin(2π/n)/(2π) = 2.0 % at n = 18 sides.
    cone = np.pi * 0.195 / 3 * (0.013**2 + 0.013 * 0.005 + 0.005**2)
    deficit = 1 - 18 * np.sin(2 * np.pi / 18) / (2 * np.pi)
    assert mesh.volumes().sum() == pytest.approx(cone * (1 - deficit), rel=1e-12)


def test_locate_reproduces_points_inside_and_slightly_outside():
    mesh = TetMesh.tapered_cylinder(0.195, 0.013, 0.005)
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 0.195, 500)
    angle = rng.uniform(0.0, 2 * np.pi, 500)
    radius = (0.013 + (0.005 - 0.013) * x / 0.195) * np.sqrt(rng.uniform(0.0, 1.0, 500))
    # Up to 3 % past the true circle: outside the inscribed polygon for some points.
    radius[:100] = (0.013 + (0.005 - 0.013) * x[:100] / 0.195) * 1.03
    points = np.stack([x, radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    index, weights = mesh.locate(points)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
    mapped = np.einsum("mk,mkj->mj", weights, mesh.nodes[mesh.tets[index]])
    np.testing.assert_allclose(mapped, points, atol=1e-15)
    # Points well inside get the tet that contains them: all weights in [0, 1].
    deep = np.hypot(points[:, 1], points[:, 2]) < 0.8 * (0.013 - 0.008 * x / 0.195)
    assert (weights[deep] >= -1e-10).all()
    # Outside points extrapolate only slightly from a nearby tet.
    assert weights.min() > -0.5


def test_locate_finds_the_containing_tet():
    mesh = TetMesh.box(size=(1.0, 1.0, 1.0), cells=(3, 3, 3))
    centroids = mesh.nodes[mesh.tets].mean(axis=1)
    index, weights = mesh.locate(centroids)
    np.testing.assert_array_equal(index, np.arange(mesh.n_tets))
    np.testing.assert_allclose(weights, 0.25, atol=1e-12)
