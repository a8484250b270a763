"""The 10-node (quadratic, P2) tetrahedron: shape functions, Gauss rule, HRZ mass lumping.

Points are given by their barycentric coordinates L = (L₀, L₁, L₂, L₃), Σ Lᵢ = 1. The
nodes are the 4 vertices, then the midpoints of the 6 edges :data:`EDGES` — VTK's order
for its quadratic tetra (VTK file formats, cell type 24). Shape functions (Zienkiewicz,
Taylor & Zhu, *The Finite Element Method: Its Basis and Fundamentals*, 7th ed.):

    vertex i:       Nᵢ = Lᵢ (2 Lᵢ − 1)
    edge (i, j):    Nᵢⱼ = 4 Lᵢ Lⱼ

On a straight-sided tet the Lᵢ are affine in x with constant gradients ∇Lᵢ (the linear
tet's shape-function gradients), so ∇N = Σₖ (∂N/∂Lₖ) ∇Lₖ exactly.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "EDGES",
    "GAUSS_POINTS",
    "GAUSS_WEIGHTS",
    "HRZ_FRACTIONS",
    "MASS_DIAGONAL",
    "shape_derivatives",
    "shape_functions",
]

EDGES = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]])
EDGES.setflags(write=False)

# Degree-2 exact 4-point rule: the permutations of (a, b, b, b), a = (5 + 3√5)/20,
# b = (5 − √5)/20, each weighing a quarter of the volume (Hammer, Marlowe & Stroud, Math.
# Tables Aids Comput. 10 (1956) 130; Zienkiewicz, Taylor & Zhu, table of tetrahedron
# rules). P2 gradients are linear, so the stiffness integrand ∇Nₐ·∇N_b is quadratic and
# this rule integrates it exactly.
_A, _B = (5.0 + 3.0 * np.sqrt(5.0)) / 20.0, (5.0 - np.sqrt(5.0)) / 20.0
GAUSS_POINTS = np.full((4, 4), _B) + np.eye(4) * (_A - _B)
GAUSS_WEIGHTS = np.full(4, 0.25)
GAUSS_POINTS.setflags(write=False)
GAUSS_WEIGHTS.setflags(write=False)

# Diagonal of the consistent mass ∫ Nₐ² dV / V, from ∫ L₀ᵃ L₁ᵇ L₂ᶜ L₃ᵈ dV =
# 6 V a! b! c! d! / (a + b + c + d + 3)! (Eisenberg & Malvern, Int. J. Numer. Meth. Eng. 7
# (1973) 574): vertex ∫ (4L⁴ − 4L³ + L²) = 4/35 − 1/5 + 1/10 = 1/70, edge ∫ 16 Lᵢ² Lⱼ² =
# 8/105. The consistent rows sum to ∫ Nₐ dV = −V/20 at a vertex, so row-sum lumping gives
# negative vertex masses.
MASS_DIAGONAL = np.array([1.0 / 70.0] * 4 + [8.0 / 105.0] * 6)
# HRZ lumping (Hinton, Rock & Zienkiewicz, Earthquake Eng. Struct. Dyn. 4 (1976) 245):
# the consistent diagonal scaled to the element's mass — 1/36 of it at each vertex, 4/27 at
# each mid-edge node, all positive; its mass centre stays the element's centroid.
HRZ_FRACTIONS = MASS_DIAGONAL / MASS_DIAGONAL.sum()
MASS_DIAGONAL.setflags(write=False)
HRZ_FRACTIONS.setflags(write=False)


def shape_functions(bary: np.ndarray) -> np.ndarray:
    """(M, 10) shape-function values at (M, 4) barycentric coordinates."""
    bary = np.asarray(bary, dtype=float).reshape(-1, 4)
    vertices = bary * (2.0 * bary - 1.0)
    edges = 4.0 * bary[:, EDGES[:, 0]] * bary[:, EDGES[:, 1]]
    return np.concatenate([vertices, edges], axis=1)


def shape_derivatives(bary: np.ndarray) -> np.ndarray:
    """(M, 10, 4) ∂Nₐ/∂Lₖ at (M, 4) barycentric coordinates (the Lₖ taken independent)."""
    bary = np.asarray(bary, dtype=float).reshape(-1, 4)
    out = np.zeros((len(bary), 10, 4))
    corner = np.arange(4)
    out[:, corner, corner] = 4.0 * bary - 1.0
    edge = np.arange(4, 10)
    i, j = EDGES[:, 0], EDGES[:, 1]
    out[:, edge, i] = 4.0 * bary[:, j]
    out[:, edge, j] = 4.0 * bary[:, i]
    return out
