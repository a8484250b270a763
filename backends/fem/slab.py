"""Tetrahedral mesh of a flat :class:`~softproxy_bench.design.SlabBody` with closed cavities.

The footprint is triangulated in the x–y plane and extruded in layers (prisms split into
3 tets, as :meth:`TetMesh.tapered_cylinder` does). The 2-D points are, for every limb, a
lattice in the limb's own (s, t) frame whose lines include the limb's edges and the
edges of the cavities in it, so the Delaunay triangulation conforms to every cavity's
rectangle and to the straight limb edges; a limb drops its lattice points inside (or
within a third of a spacing of) an earlier limb, where the earlier one meshes the
overlap. The z levels include the bottom layer's top and every cavity's floor and roof.
The tets of a cavity's box are left out, so each cavity is a closed hole inside the
solid; its surface is the set of solid boundary faces it shares with the removed tets.

The mesh is checked, not trusted: each cavity's triangles must tile its rectangle exactly
and every removed tet's face must be a face of the solid or of the same cavity (a closed
surface), else :class:`ValueError` says which cavity failed at which resolution.

Lengths in m.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from softproxy_bench.design import Cavity, SlabBody

from .mesh import TetMesh

__all__ = ["SlabMesh", "slab_mesh"]


@dataclass(frozen=True)
class SlabMesh:
    """A slab body's tet mesh.

    Attributes:
        mesh: the solid's tets (cavities excluded).
        bottom: (T,) True for a tet of the bottom layer z ∈ [0, bottom_thickness].
        cavity_faces: per cavity (design order), (F, 3) node indices of its surface
            triangles, oriented out of the solid (into the cavity).
        spacing: (in-plane, vertical) target element sizes used, m.
        prisms: (P, 3) the tets of each extruded prism (the solid's tets, in threes).
    """

    mesh: TetMesh
    bottom: np.ndarray
    cavity_faces: tuple[np.ndarray, ...]
    spacing: tuple[float, float]
    prisms: np.ndarray


def _breaks(edges: Sequence[float], spacing: float) -> np.ndarray:
    """Sorted break points with every interval between ``edges`` cut into equal pieces of
    at most ``spacing``."""
    edges = np.unique(np.round(np.asarray(edges, dtype=float), 12))
    pieces = [edges[:1]]
    for a, b in itertools.pairwise(edges):
        n = max(1, int(np.ceil((b - a) / spacing - 1e-9)))
        pieces.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(pieces)


def _in_cavity_xy(body: SlabBody, cavity: Cavity, xy: np.ndarray, tol: float) -> np.ndarray:
    s, t = body.limb(cavity.limb).local(xy)
    return (
        (s > cavity.span[0] + tol)
        & (s < cavity.span[1] - tol)
        & (np.abs(t) < cavity.width / 2 - tol)
    )


def _face_keys(faces: np.ndarray, n: int) -> np.ndarray:
    f = np.sort(faces, axis=1)
    return (f[:, 0] * n + f[:, 1]) * n + f[:, 2]


def _lattice(body: SlabBody, cavities: Sequence[Cavity], h: float):
    """2-D lattice points of every limb, and every cavity's boundary as point pairs."""
    points, segments = [], []
    for k, limb in enumerate(body.limbs):
        s_edges = [0.0, limb.length]
        t_edges = [-limb.width / 2, limb.width / 2]
        for cavity in cavities:
            if cavity.limb == limb.name:
                s_edges += list(cavity.span)
                t_edges += [-cavity.width / 2, cavity.width / 2]
        s_lines, t_lines = _breaks(s_edges, h), _breaks(t_edges, h)
        start, end = np.asarray(limb.start), np.asarray(limb.end)
        along = (end - start) / limb.length
        across = np.array([-along[1], along[0]])

        def to_xy(s, t, start=start, along=along, across=across):
            return start + np.reshape(s, (-1, 1)) * along + np.reshape(t, (-1, 1)) * across

        s, t = np.meshgrid(s_lines, t_lines, indexing="ij")
        xy = to_xy(s.ravel(), t.ravel())
        own = np.zeros(len(xy), dtype=bool)  # on or in a cavity of this limb: always kept
        for cavity in cavities:
            if cavity.limb == limb.name:
                own |= _in_cavity_xy(body, cavity, xy, -1e-9 * h)
        kept, xy = xy[own], xy[~own]
        for earlier in body.limbs[:k]:
            es, et = earlier.local(xy)
            clear = h / 3
            inside = (
                (es > -clear)
                & (es < earlier.length + clear)
                & (np.abs(et) < earlier.width / 2 + clear)
            )
            xy = xy[~inside]
        points += [kept, xy]
        for cavity in cavities:
            if cavity.limb != limb.name:
                continue
            s_in = s_lines[
                (s_lines >= cavity.span[0] - 1e-12) & (s_lines <= cavity.span[1] + 1e-12)
            ]
            half = cavity.width / 2
            t_in = t_lines[np.abs(t_lines) <= half + 1e-12]
            for line in (
                to_xy(s_in, np.full(len(s_in), -half)),
                to_xy(s_in, np.full(len(s_in), half)),
                to_xy(np.full(len(t_in), cavity.span[0]), t_in),
                to_xy(np.full(len(t_in), cavity.span[1]), t_in),
            ):
                segments += list(itertools.pairwise(line))
    return np.concatenate(points), segments


def _triangulate(body: SlabBody, cavities: Sequence[Cavity], h: float, max_rounds: int = 20):
    """Conforming triangulation of the footprint: Delaunay of the lattice, each cavity
    edge missing from it split at its midpoint until all are edges (conforming Delaunay
    by edge splitting); triangles outside the footprint and round-off slivers dropped."""
    xy, segments = _lattice(body, cavities, h)
    for _ in range(max_rounds):
        # Cavity boundary points coincide with lattice points: merge by position.
        _, first = np.unique(np.round(xy / (1e-6 * h)).astype(np.int64), axis=0, return_index=True)
        xy = xy[np.sort(first)]
        tree = cKDTree(xy)
        triangles = Delaunay(xy).simplices
        corners = xy[triangles]
        areas = 0.5 * np.abs(
            (corners[:, 1, 0] - corners[:, 0, 0]) * (corners[:, 2, 1] - corners[:, 0, 1])
            - (corners[:, 2, 0] - corners[:, 0, 0]) * (corners[:, 1, 1] - corners[:, 0, 1])
        )
        keep = body.contains(corners.mean(axis=1)) & (areas > 1e-6 * h * h)
        triangles = np.sort(triangles[keep], axis=1)
        edges = {
            tuple(e)
            for e in np.concatenate(
                [triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [0, 2]]]
            )
        }
        missing, kept = [], []
        ends = np.array(segments)  # (S, 2, 2)
        distance, nearest = tree.query(ends.reshape(-1, 2))
        if distance.max() > 1e-6 * h:
            raise ValueError("a cavity corner or edge point is missing from the lattice")
        nearest = np.sort(nearest.reshape(-1, 2), axis=1)
        for (a, b), (ia, ib) in zip(segments, nearest, strict=True):
            if (ia, ib) in edges:
                kept.append((a, b))
            else:
                middle = 0.5 * (a + b)
                missing.append(middle)
                kept += [(a, middle), (middle, b)]
        segments = kept
        if not missing:
            break
        xy = np.vstack([xy, missing])
    else:
        raise ValueError(f"cavity edges not recovered after {max_rounds} rounds of splitting")
    used = np.unique(triangles)
    renumber = np.full(len(xy), -1)
    renumber[used] = np.arange(len(used))
    xy, triangles = xy[used], renumber[triangles]
    corners = xy[triangles]
    centroids = corners.mean(axis=1)
    areas = 0.5 * np.abs(
        (corners[:, 1, 0] - corners[:, 0, 0]) * (corners[:, 2, 1] - corners[:, 0, 1])
        - (corners[:, 2, 0] - corners[:, 0, 0]) * (corners[:, 1, 1] - corners[:, 0, 1])
    )
    in_cavity = []
    for cavity in cavities:
        inside = _in_cavity_xy(body, cavity, centroids, 1e-9 * h)
        rectangle = (cavity.span[1] - cavity.span[0]) * cavity.width
        if abs(areas[inside].sum() - rectangle) > 1e-9 * rectangle:
            raise ValueError(
                f"cavity {cavity.name!r}: the triangulation does not conform to its "
                f"rectangle ({areas[inside].sum():.6e} m² of triangles vs {rectangle:.6e} m²)"
            )
        in_cavity.append(inside)
    return xy, triangles, in_cavity


def slab_mesh(
    body: SlabBody,
    cavities: Sequence[Cavity] = (),
    resolution: float = 1.0,
    spacing: float = 4e-3,
    vertical_spacing: float = 2e-3,
) -> SlabMesh:
    """Mesh a slab body with its cavities (module docstring).

    Args:
        body: footprint, thickness, bottom layer.
        cavities: the closed chambers (boxes in their limbs' frames).
        resolution: refinement (> 0): the spacings are divided by it, so doubling it
            doubles the nodes per dimension.
        spacing: in-plane element size at resolution 1, m (every interval between two
            edges of a limb or cavity gets at least one element).
        vertical_spacing: element height at resolution 1, m (at least one element through
            the bottom layer, each cavity's height and the roof).

    Raises:
        ValueError: if a cavity is not a closed box inside the solid at this resolution.
    """
    if not resolution > 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    # A row of chambers is meshed as one box cavity per chamber; their surfaces are then
    # gathered per design cavity (connected chambers share one pressure).
    owner = [c for c, cavity in enumerate(cavities) for _ in range(cavity.chambers)]
    cavities = [
        replace(cavity, span=span, chambers=1, wall=0.0)
        for cavity in cavities
        for span in cavity.chamber_spans()
    ]
    h, hz = spacing / resolution, vertical_spacing / resolution
    xy, triangles, in_cavity = _triangulate(body, cavities, h)
    # Extrusion.
    # Extrusion.
    z_edges = [0.0, body.bottom_thickness, body.thickness]
    for cavity in cavities:
        z_edges += list(cavity.height)
    z = _breaks(z_edges, hz)
    n_xy, n_layers = len(xy), len(z) - 1
    nodes = np.concatenate([np.column_stack([xy, np.full(n_xy, zk)]) for zk in z])
    layer = np.arange(n_layers)[:, None, None] * n_xy
    b, t = triangles[None] + layer, triangles[None] + layer + n_xy
    # Prism (bottom v0 < v1 < v2, top v0' v1' v2') -> 3 tets whose quad-face diagonals run
    # from the lower-numbered bottom node to the higher top node: neighbours agree.
    tets = np.stack(
        [
            np.stack([b[..., 0], b[..., 1], b[..., 2], t[..., 2]], axis=-1),
            np.stack([b[..., 0], b[..., 1], t[..., 1], t[..., 2]], axis=-1),
            np.stack([b[..., 0], t[..., 0], t[..., 1], t[..., 2]], axis=-1),
        ],
        axis=2,
    )  # (layers, triangles, 3, 4)
    mid_z = (0.5 * (z[:-1] + z[1:]))[:, None, None] * np.ones(tets.shape[:3])
    label = np.full(tets.shape[:3], -1, dtype=np.int64)  # -1 solid, c for cavity c
    for c, cavity in enumerate(cavities):
        inside_z = (mid_z > cavity.height[0]) & (mid_z < cavity.height[1])
        label[inside_z & in_cavity[c][None, :, None]] = c
    tets, mid_z, label = tets.reshape(-1, 4), mid_z.ravel(), label.ravel()
    negative = np.linalg.det(np.transpose(nodes[tets[:, 1:]] - nodes[tets[:, :1]], (0, 2, 1))) < 0
    tets[negative, 2:] = tets[negative, 3:1:-1]
    solid = label < 0
    # Drop the nodes only cavities use.
    used = np.unique(tets[solid])
    renumber = np.full(len(nodes), -1)
    renumber[used] = np.arange(len(used))
    mesh = TetMesh(nodes[used], renumber[tets[solid]])
    n = mesh.n_nodes
    boundary = mesh.boundary_faces()
    boundary_keys = _face_keys(boundary, n)
    local = np.array([[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]])
    cavity_faces = []
    for c, cavity in enumerate(cavities):
        faces = tets[label == c][:, local].reshape(-1, 3)
        keys, counts = np.unique(_face_keys(faces, len(nodes)), return_counts=True)
        outer = keys[counts == 1]  # the cavity region's own boundary, old numbering
        outer_faces = np.stack(
            [outer // len(nodes) ** 2, outer // len(nodes) % len(nodes), outer % len(nodes)], 1
        )
        mapped = renumber[outer_faces]
        if (mapped < 0).any():
            raise ValueError(f"cavity {cavity.name!r} has a face not on the solid")
        shared = np.isin(boundary_keys, _face_keys(mapped, n))
        if shared.sum() != len(outer):
            raise ValueError(
                f"cavity {cavity.name!r} is not closed inside the solid at resolution "
                f"{resolution}: {len(outer) - shared.sum()} of its faces are open"
            )
        cavity_faces.append(boundary[shared])
    bottom = mid_z[solid] < body.bottom_thickness
    grouped = [
        np.concatenate([f for f, o in zip(cavity_faces, owner, strict=True) if o == c])
        for c in range(max(owner, default=-1) + 1)
    ]
    # A prism's three tets share its label, so the solid keeps whole prisms, in order.
    prisms = np.arange(mesh.n_tets).reshape(-1, 3)
    return SlabMesh(mesh, bottom, tuple(grouped), (h, hz), prisms)
