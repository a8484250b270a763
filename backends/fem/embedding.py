"""Points carried by a deforming tet mesh: the skeleton state points and the shared surface
mesh of a design, located once in the rest mesh and mapped barycentrically after."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from softproxy_bench.design import RobotDesign
from softproxy_bench.skeleton import Skeleton

from .mesh import TetMesh

__all__ = ["Embedding", "design_embeddings"]


@dataclass(frozen=True)
class Embedding:
    """Points as fixed barycentric combinations of tet corners.

    Attributes:
        nodes: (M, 4) node indices of each point's tet.
        weights: (M, 4) barycentric weights (extrapolating slightly for a point just off
            the mesh, see :meth:`TetMesh.locate`).
    """

    nodes: np.ndarray
    weights: np.ndarray

    @classmethod
    def locate(cls, mesh: TetMesh, points: np.ndarray) -> Embedding:
        tets, weights = mesh.locate(points)
        return cls(mesh.tets[tets], weights)

    def __call__(self, positions: np.ndarray) -> np.ndarray:
        """(M, 3) the points for node positions (N, 3), m."""
        return np.einsum("kj,kjd->kd", self.weights, positions[self.nodes])

    def matrix(self, n_nodes: int) -> sp.csr_array:
        """(3M, 3N) the same map on flattened coordinates: points = matrix @ positions."""
        m = len(self.nodes)
        rows = 3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :]
        cols = 3 * self.nodes[:, :, None] + np.arange(3)[None, None, :]
        values = np.broadcast_to(self.weights[:, :, None], cols.shape)
        rows = np.broadcast_to(rows, cols.shape)
        return sp.csr_array(
            (values.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * m, 3 * n_nodes)
        )


def design_embeddings(mesh: TetMesh, design: RobotDesign) -> tuple[Embedding, Embedding]:
    """(state points, surface vertices) of ``design`` in its FEM mesh: the skeleton's rest
    state points (``design.n_state_points`` along the beams) and the shared surface mesh."""
    skeleton = Skeleton.from_design(design)
    j, k, w = skeleton.points_along(design.n_state_points)
    rest = (1 - w[:, None]) * skeleton.positions[j] + w[:, None] * skeleton.positions[k]
    return Embedding.locate(mesh, rest), Embedding.locate(mesh, design.surface.vertices)
