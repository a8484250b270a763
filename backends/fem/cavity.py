"""Closed cavities inside a FEM body: their volume V(x) and its gradient ∂V/∂x.

A cavity is a closed triangulated surface of mesh nodes, oriented out of the solid (into
the cavity). By the divergence theorem its volume is

    V(x) = −(1/6) Σ_faces x_a · (x_b × x_c),

exact for the piecewise-linear surface, and ∂V/∂x_a = −(1/6) Σ_{faces ∋ a} x_b × x_c (a, b,
c in the face's cyclic order): the area-weighted normals, so a pressure p on the walls puts
the nodal forces p ∂V/∂x on the solid. Units: m, m³, m².
"""

from __future__ import annotations

import numpy as np

__all__ = ["CavitySurface"]


class CavitySurface:
    """A closed cavity's surface.

    Args:
        faces: (F, 3) node indices, oriented out of the solid (into the cavity).
        n_nodes: number of mesh nodes N.
    """

    def __init__(self, faces: np.ndarray, n_nodes: int) -> None:
        self.faces = np.asarray(faces, dtype=np.int64)
        self.n_nodes = int(n_nodes)
        self.nodes = np.unique(self.faces)
        # Each face corner's position in ``nodes``: the gradient is gathered onto them.
        self._slot = np.searchsorted(self.nodes, self.faces)

    def volume(self, positions: np.ndarray) -> float:
        """V(x), m³ (> 0 for a closed cavity oriented as documented)."""
        a, b, c = (positions[self.faces[:, k]] for k in range(3))
        return -float(np.einsum("fi,fi->", a, np.cross(b, c))) / 6.0

    def gradient(self, positions: np.ndarray) -> np.ndarray:
        """(len(nodes), 3) ∂V/∂x on the surface nodes ``nodes``, m²."""
        a, b, c = (positions[self.faces[:, k]] for k in range(3))
        corner = -np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1) / 6.0
        slot = self._slot.ravel()
        corner = corner.reshape(-1, 3)
        m = len(self.nodes)
        return np.stack(
            [np.bincount(slot, weights=corner[:, i], minlength=m) for i in range(3)], axis=1
        )
