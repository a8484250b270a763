"""Tetrahedral meshes: validation, generators (box, tapered cylinder) and point location.

All lengths are in metres. A tetrahedron ``(a, b, c, d)`` is positively oriented when
``det[b - a, c - a, d - a] > 0``; every mesh built here is, and :class:`TetMesh` rejects
any other.
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
from scipy.spatial import Delaunay, cKDTree

__all__ = ["TetMesh"]

# A tet whose signed volume is below this fraction of the mean |volume| is degenerate: far
# below any element a mesher would emit (a 1e-8 volume ratio is an edge ratio of ~1e-3
# squashed flat), far above round-off of the determinant (~1e-16 relative).
_DEGENERATE_RATIO = 1e-8


def _edge_matrices(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(T, 3, 3) matrices whose columns are the edges b - a, c - a, d - a, m."""
    corners = nodes[tets]
    return np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))


class TetMesh:
    """A conforming mesh of linear tetrahedra.

    Args:
        nodes: (N, 3) rest positions, m.
        tets: (T, 4) node indices, each tet positively oriented.

    Raises:
        ValueError: on bad shapes, out-of-range indices, or an inverted or degenerate tet
            (the message names the first offending element and its signed volume).
    """

    def __init__(self, nodes: np.ndarray, tets: np.ndarray) -> None:
        nodes = np.array(nodes, dtype=float)
        tets = np.array(tets, dtype=np.int64)
        if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 4:
            raise ValueError(f"nodes must be (N >= 4, 3), got {nodes.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) < 1:
            raise ValueError(f"tets must be (T >= 1, 4), got {tets.shape}")
        if tets.min() < 0 or tets.max() >= len(nodes):
            raise ValueError(f"tets index nodes outside [0, {len(nodes) - 1}]")
        if not np.isfinite(nodes).all():
            raise ValueError("nodes contain non-finite coordinates")
        volumes = np.linalg.det(_edge_matrices(nodes, tets)) / 6.0
        threshold = _DEGENERATE_RATIO * np.abs(volumes).mean()
        bad = np.flatnonzero(volumes <= threshold)
        if bad.size:
            e = int(bad[0])
            kind = "inverted" if volumes[e] < -threshold else "degenerate"
            raise ValueError(
                f"tet {e} (nodes {tets[e].tolist()}) is {kind}: signed volume "
                f"{volumes[e]:.3e} m³ (mean |volume| {np.abs(volumes).mean():.3e} m³); "
                f"{bad.size} bad tet(s) in all"
            )
        nodes.setflags(write=False)
        tets.setflags(write=False)
        volumes.setflags(write=False)
        self._nodes = nodes
        self._tets = tets
        self._volumes = volumes
        self._locator: tuple[cKDTree, np.ndarray] | None = None

    @property
    def nodes(self) -> np.ndarray:
        """(N, 3) rest positions, m (read-only)."""
        return self._nodes

    @property
    def tets(self) -> np.ndarray:
        """(T, 4) node indices (read-only)."""
        return self._tets

    @property
    def n_nodes(self) -> int:
        """Number of nodes N."""
        return len(self._nodes)

    @property
    def n_tets(self) -> int:
        """Number of tetrahedra T."""
        return len(self._tets)

    def volumes(self) -> np.ndarray:
        """(T,) rest volumes of the tets, m³ (all > 0)."""
        return self._volumes

    def __repr__(self) -> str:
        return f"TetMesh(n_nodes={self.n_nodes}, n_tets={self.n_tets})"

    def boundary_faces(self) -> np.ndarray:
        """(F, 3) node indices of the faces used by one tet only, oriented outward."""
        # Faces opposite node 0..3, each listed counter-clockwise seen from outside: for a
        # positively oriented tet, (x_b − x_a) × (x_c − x_a) points away from the 4th node.
        local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
        faces = self._tets[:, local].reshape(-1, 3)
        keys = np.sort(faces, axis=1)
        _, index, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
        return faces[np.sort(index[counts == 1])]

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Barycentric coordinates of points in the rest mesh.

        A point inside the mesh gets the tet containing it (weights in [0, 1]). A point
        outside (a surface vertex slightly off the tet surface, say) gets the tet where it
        is the least outside, and weights that extrapolate from it (some slightly
        negative) — so ``weights @ nodes[tets[index]]`` reproduces every point exactly.

        Args:
            points: (M, 3) positions, m.

        Returns:
            ``(index, weights)``: (M,) tet indices and (M, 4) barycentric weights summing
            to 1, one per tet corner in the order of :attr:`tets`.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if self._locator is None:
            centroids = self._nodes[self._tets].mean(axis=1)
            inverse_edges = np.linalg.inv(_edge_matrices(self._nodes, self._tets))
            self._locator = (cKDTree(centroids), inverse_edges)
        tree, inverse_edges = self._locator
        index = np.empty(len(points), dtype=np.int64)
        weights = np.empty((len(points), 4))
        todo = np.arange(len(points))
        # Candidates: the tets with the nearest centroids, 16 then 128 of them for the points
        # not inside any of the first 16; a point outside the 128 nearest is outside the mesh.
        for k in (min(16, self.n_tets), min(128, self.n_tets)):
            if not todo.size:
                break
            _, candidates = tree.query(points[todo], k=k)
            candidates = candidates.reshape(len(todo), k)
            origin = self._nodes[self._tets[candidates, 0]]
            local = np.einsum(
                "mkij,mkj->mki", inverse_edges[candidates], points[todo, None] - origin
            )
            bary = np.concatenate([1.0 - local.sum(axis=2, keepdims=True), local], axis=2)
            least = bary.min(axis=2)
            best = least.argmax(axis=1)
            inside = least[np.arange(len(todo)), best] >= -1e-10
            done = inside | (k == min(128, self.n_tets))
            rows = todo[done]
            index[rows] = candidates[done, best[done]]
            weights[rows] = bary[done, best[done]]
            todo = todo[~done]
        return index, weights

    @classmethod
    def box(
        cls,
        size: tuple[float, float, float],
        cells: tuple[int, int, int],
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> TetMesh:
        """An axis-aligned box from ``origin`` to ``origin + size``.

        Each of the ``cells`` hexahedra is split into 6 tets sharing a main diagonal
        (Kuhn's triangulation), the cell mirrored along each axis where its index along
        that axis is odd: the diagonals alternate, faces still match, and a cantilever
        bends closer to beam theory than with one diagonal direction everywhere (tip error
        4 % instead of 6 % at 8 cells through the thickness).

        Args:
            size: (3,) edge lengths, m.
            cells: (3,) number of cells per axis (each >= 1).
            origin: (3,) lowest corner, m.
        """
        size = np.asarray(size, dtype=float)
        cells = np.asarray(cells, dtype=np.int64)
        if size.shape != (3,) or cells.shape != (3,) or (size <= 0).any() or (cells < 1).any():
            raise ValueError(f"size must be 3 lengths > 0 and cells 3 counts >= 1: {size}, {cells}")
        axes = [np.linspace(0.0, s, c + 1) for s, c in zip(size, cells, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        nodes = grid + np.asarray(origin, dtype=float)
        shape = cells + 1
        corner = np.stack(
            np.meshgrid(*[np.arange(c) for c in cells], indexing="ij"), axis=-1
        ).reshape(-1, 3)
        mirrored = (corner % 2 == 1)[:, None, :]
        tets = []
        for perm in permutations(range(3)):
            # Path 0 -> e_p0 -> e_p0 + e_p1 -> (1, 1, 1) through the cell's corners.
            steps = np.zeros((4, 3), dtype=np.int64)
            for i, axis in enumerate(perm):
                steps[i + 1 :, axis] += 1
            ijk = corner[:, None, :] + np.where(mirrored, 1 - steps[None], steps[None])
            tets.append(np.ravel_multi_index(tuple(np.moveaxis(ijk, -1, 0)), shape))
        tets = np.concatenate(tets)
        return cls(nodes, _orient(nodes, tets))

    @classmethod
    def tapered_cylinder(
        cls,
        length: float,
        radius_start: float,
        radius_end: float,
        resolution: int = 3,
        aspect: float = 3.0,
    ) -> TetMesh:
        """A truncated cone along +x from x = 0, its axis on y = z = 0.

        Each cross-section is a disk of ``resolution`` concentric rings (ring k has 6k
        nodes), Delaunay-triangulated once and scaled to the local radius; consecutive
        sections are joined by prisms split into 3 tets. The sections are spaced so that
        the axial spacing stays ``aspect`` × the local radial spacing r(x) / resolution
        (graded along a taper). Doubling ``resolution`` doubles the nodes per dimension.
        The Trunk (0.195 m, 0.013 → 0.005 m) gets 888 nodes at the default resolution 3.

        Args:
            length: L, m.
            radius_start: radius at x = 0, m.
            radius_end: radius at x = L, m.
            resolution: rings per cross-section (>= 1).
            aspect: axial / radial element spacing.
        """
        if not (length > 0 and radius_start > 0 and radius_end > 0 and resolution >= 1):
            raise ValueError("length, radii must be > 0 m and resolution >= 1")
        rings = [np.zeros((1, 2))]
        for k in range(1, resolution + 1):
            angle = 2.0 * np.pi * np.arange(6 * k) / (6 * k)
            rings.append(k / resolution * np.stack([np.cos(angle), np.sin(angle)], axis=1))
        disk = np.concatenate(rings)
        triangles = Delaunay(disk).simplices
        # Spacing dx = c · r(x): radii fall geometrically along the length.
        if np.isclose(radius_start, radius_end):
            n_layers = max(1, round(resolution * length / (aspect * radius_start)))
            x = np.linspace(0.0, length, n_layers + 1)
        else:
            slope = (radius_start - radius_end) / length
            span = length * np.log(radius_start / radius_end) / (radius_start - radius_end)
            n_layers = max(1, round(resolution * span / aspect))
            radii = radius_start * (radius_end / radius_start) ** (
                np.arange(n_layers + 1) / n_layers
            )
            x = (radius_start - radii) / slope
            x[[0, -1]] = 0.0, length
        radius = radius_start + (radius_end - radius_start) * x / length
        n_disk = len(disk)
        nodes = np.empty((len(x), n_disk, 3))
        nodes[..., 0] = x[:, None]
        nodes[..., 1:] = radius[:, None, None] * disk[None]
        # Prism (bottom v0 < v1 < v2, top v0' v1' v2') -> 3 tets whose quad-face diagonals
        # run from the lower-numbered bottom node to the higher top node: a rule that only
        # depends on the face, so neighbouring prisms agree.
        v = np.sort(triangles, axis=1)
        layer = np.arange(n_layers)[:, None, None] * n_disk
        b, t = v[None] + layer, v[None] + layer + n_disk
        tets = np.concatenate(
            [
                np.stack([b[..., 0], b[..., 1], b[..., 2], t[..., 2]], axis=-1),
                np.stack([b[..., 0], b[..., 1], t[..., 1], t[..., 2]], axis=-1),
                np.stack([b[..., 0], t[..., 0], t[..., 1], t[..., 2]], axis=-1),
            ]
        ).reshape(-1, 4)
        nodes = nodes.reshape(-1, 3)
        return cls(nodes, _orient(nodes, tets))


def _orient(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Tets with their last two nodes swapped where they were negatively oriented."""
    negative = np.linalg.det(_edge_matrices(nodes, tets)) < 0
    tets = tets.copy()
    tets[negative, 2:] = tets[negative, 3:1:-1]
    return tets
