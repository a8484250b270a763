"""Ten-node (quadratic) tetrahedral meshes built from linear ones.

Each edge of the linear mesh gets one node at its midpoint, shared by every tet around
it; the elements stay straight-sided (affine), so a curved boundary stays as faceted as
the linear mesh's. The linear mesh's nodes come first, in their order: a vertex index of
the linear mesh is the same node here. Lengths in metres.
"""

from __future__ import annotations

import numpy as np

from .mesh import TetMesh
from .quadratic_element import EDGES

__all__ = ["QuadraticTetMesh"]


class QuadraticTetMesh:
    """A conforming mesh of 10-node tetrahedra on the vertices and edges of a TetMesh.

    Args:
        linear: the mesh of 4-node tets (validated: positively oriented, none degenerate).

    Attributes:
        linear: that mesh.
        edges: (E, 2) vertex indices of the edge whose midpoint is node ``n_vertices + k``.
    """

    def __init__(self, linear: TetMesh) -> None:
        self.linear = linear
        ends = np.sort(linear.tets[:, EDGES], axis=2).reshape(-1, 2)
        edges, inverse = np.unique(ends, axis=0, return_inverse=True)
        nodes = np.concatenate([linear.nodes, 0.5 * linear.nodes[edges].sum(axis=1)])
        tets = np.concatenate(
            [linear.tets, linear.n_nodes + inverse.reshape(linear.n_tets, len(EDGES))], axis=1
        )
        for array in (edges, nodes, tets):
            array.setflags(write=False)
        self.edges = edges
        self._nodes = nodes
        self._tets = tets

    @property
    def nodes(self) -> np.ndarray:
        """(N, 3) rest positions, m: the linear mesh's vertices, then the edge midpoints."""
        return self._nodes

    @property
    def tets(self) -> np.ndarray:
        """(T, 10) node indices: the 4 vertices of the linear tet, then its edges' midpoints
        in :data:`~.quadratic_element.EDGES` order."""
        return self._tets

    @property
    def n_nodes(self) -> int:
        """Number of nodes N (vertices and mid-edge nodes)."""
        return len(self._nodes)

    @property
    def n_vertices(self) -> int:
        """Number of vertex nodes, the linear mesh's N (they are nodes 0 … n_vertices − 1)."""
        return self.linear.n_nodes

    @property
    def n_tets(self) -> int:
        """Number of tetrahedra T."""
        return self.linear.n_tets

    def volumes(self) -> np.ndarray:
        """(T,) rest volumes, m³ (the linear tets': the elements are straight-sided)."""
        return self.linear.volumes()

    def __repr__(self) -> str:
        return f"QuadraticTetMesh(n_nodes={self.n_nodes}, n_tets={self.n_tets})"
