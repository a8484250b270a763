"""The cantilever the FEM's convergence and its peers are measured on, and its references.

A beam 0.3 × 0.03 × 0.03 m, every node of its x = 0 face clamped, sagging under gravity
(9.81 m/s² along −z); the sag is the beam axis's at the tip, the point (L, a/2, a/2).
References:

- Timoshenko beam theory, δ = q L⁴/(8 E I) + q L²/(2 κ G A), q = ρ g A, κ = 5/6
  (Timoshenko & Gere, *Mechanics of Materials*). It leaves out two effects the 3-D model
  has: the geometric nonlinearity of a 4.4 % sag, and at ν ≠ 0 the clamp's restraint of
  the root fibres' Poisson contraction.
- So the 3-D model's own limit δ* and its observed order p come from Richardson
  extrapolation, δ_h = δ* + C hᵖ through three meshes refined by one ratio (Roache,
  *Verification and Validation in Computational Science and Engineering*).
"""

from __future__ import annotations

import time

import numpy as np

from softproxy_bench.backends.fem import FEMSimulation, Material, QuadraticTetMesh, TetMesh

__all__ = ["GRAVITY", "LENGTH", "SIDE", "richardson", "static_sag", "timoshenko"]

LENGTH, SIDE, GRAVITY = 0.3, 0.03, 9.81  # m, m, m/s²


def timoshenko(material: Material) -> float:
    """Timoshenko's tip deflection of the cantilever under its own weight, m."""
    area, inertia = SIDE**2, SIDE**4 / 12
    q = material.density * GRAVITY * area
    shear = material.young / (2 * (1 + material.poisson))
    bending = q * LENGTH**4 / (8 * material.young * inertia)
    return bending + q * LENGTH**2 / (2 * 5 / 6 * shear * area)


def static_sag(element: str, along: int, material: Material) -> dict:
    """The static sag (``solve_static``, Newton), m, of ``element`` (``"P1"``, ``"P2"``) tets on
    (n, n/10, n/10) cells, with the node count, Newton iterations and the setup and solve
    wall times, s."""
    cells = (along, along // 10, along // 10)
    linear = TetMesh.box(size=(LENGTH, SIDE, SIDE), cells=cells)
    start = time.perf_counter()
    mesh = QuadraticTetMesh(linear) if element == "P2" else linear
    sim = FEMSimulation(mesh, material, fixed=mesh.nodes[:, 0] < 1e-9, gravity=(0, 0, -GRAVITY))
    setup = time.perf_counter() - start
    start = time.perf_counter()
    # Tight: the differences between meshes must stand above the solver's tolerance.
    iterations = sim.solve_static(tol=1e-10)
    wall = time.perf_counter() - start
    distance = np.linalg.norm(mesh.nodes - [LENGTH, SIDE / 2, SIDE / 2], axis=1)
    tip = int(np.argmin(distance))
    if distance[tip] > 1e-12:
        raise ValueError(f"no node on the tip's axis for cells {cells}")
    return {
        "element": element,
        "cells": cells,
        "h": LENGTH / along,
        "nodes": mesh.n_nodes,
        "sag": float(mesh.nodes[tip, 2] - sim.positions[tip, 2]),
        "setup": setup,
        "wall": wall,
        "iterations": iterations,
    }


def richardson(h: np.ndarray, sag: np.ndarray) -> tuple[float, float] | None:
    """(δ*, p) with δ_h = δ* + C hᵖ through three (h, δ) points refined by one ratio r:
    p = log((δ₁ − δ₀)/(δ₂ − δ₁)) / log r, δ* = δ₂ + (δ₂ − δ₁)/(rᵖ − 1); None when the
    three are not monotone (no such p)."""
    ratio = h[0] / h[1]
    if not np.isclose(h[1] / h[2], ratio, rtol=1e-12):
        raise ValueError(f"refinements by {ratio} then {h[1] / h[2]}: one ratio needed")
    steps = np.diff(sag)
    if not steps[0] * steps[1] > 0:
        return None
    p = float(np.log(steps[0] / steps[1]) / np.log(ratio))
    return float(sag[2] + steps[1] / (ratio**p - 1)), p
