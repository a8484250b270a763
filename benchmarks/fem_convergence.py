"""Cantilever sag against mesh resolution, linear (P1) and quadratic (P2) tets.

    OPENBLAS_NUM_THREADS=1 python benchmarks/fem_convergence.py [--quick] [--poisson 0.3]

The beam of ``tests/fem/test_fem_statics.py`` (:mod:`softproxy_bench.bench.cantilever`,
which holds the solve and the references): 0.3 × 0.03 × 0.03 m, E = 1e7 Pa, ρ = 1000
kg/m³, every node of the x = 0 face fixed, gravity −z, solved by ``solve_static`` (the
corotational, geometrically nonlinear statics). The sag is the beam axis's at the tip (the
node at x = L, y = z = a/2), compared with Timoshenko beam theory, δ = q L⁴/(8 E I) +
q L²/(2 κ G A), q = ρ g A, κ = 5/6 (Timoshenko & Gere, *Mechanics of Materials*).

Beam theory leaves out two effects that the 3D model has: the geometric nonlinearity of a
4.4 % sag (−0.15 %), and at ν ≠ 0 the clamp's restraint of the root fibres' Poisson
contraction (about −0.9 % at ν = 0.3). The convergence order is therefore the observed
order of the 3D model itself (Roache, *Verification and Validation in Computational
Science and Engineering*): the p for which δ_h = δ* + C hᵖ passes through a row's sag and
the two before it, h the cell length — no reference needed; "–" where those three are not
monotone (converged to the solver's tolerance). δ* is that fit's limit on the three
finest P2 meshes. Times are wall-clock seconds of ``solve_static`` alone (the setup, which
builds the sparsity pattern once, is its own column), with single-threaded BLAS. The
finest meshes (46 529 nodes) take ~1 min each and ~4 GB; ``--quick`` skips them.
"""

from __future__ import annotations

import argparse

import numpy as np
from softproxy_bench.backends.fem import Material

from softproxy_bench.bench.cantilever import LENGTH, SIDE, richardson, static_sag, timoshenko

# Doubling, so that P1 and P2 share node counts row by row (a P2 mesh's nodes are the grid
# at half its cells' spacing) and each element's meshes refine by one ratio.
CELLS_ALONG = {"P1": (20, 40, 80, 160), "P2": (10, 20, 40, 80)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip each element's finest mesh")
    parser.add_argument("--poisson", type=float, default=0.3, help="ν (default 0.3)")
    args = parser.parse_args()
    material = Material(young=1e7, poisson=args.poisson, density=1000.0)
    reference = timoshenko(material)
    rows = []
    for element, sizes in CELLS_ALONG.items():
        for along in sizes[:-1] if args.quick else sizes:
            rows.append(static_sag(element, along, material))
    for element in CELLS_ALONG:
        mine = [r for r in rows if r["element"] == element]
        for k, r in enumerate(mine):
            triple = mine[max(k - 2, 0) : k + 1]
            h, sag = (np.array([m[key] for m in triple]) for key in ("h", "sag"))
            r["fit"] = richardson(h, sag) if len(triple) == 3 else None
    finest = rows[-1]
    limit = finest["sag"] if finest["fit"] is None else finest["fit"][0]
    source = "the finest P2 sag" if finest["fit"] is None else "the fit on the three finest P2"
    print(
        f"Cantilever {LENGTH} × {SIDE} × {SIDE} m, E = {material.young:g} Pa, "
        f"ν = {material.poisson:g}: Timoshenko δ = {1e3 * reference:.4f} mm; 3D limit δ* = "
        f"{1e3 * limit:.4f} mm ({100 * (limit / reference - 1):+.2f} %, {source}).\n"
    )
    print(
        "| element | cells | nodes | sag (mm) | vs Timoshenko | vs δ* | order p "
        "| Newton its | setup (s) | solve (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        order = "–" if r["fit"] is None else f"{r['fit'][1]:.2f}"
        print(
            f"| {r['element']} | {'×'.join(map(str, r['cells']))} | {r['nodes']} "
            f"| {1e3 * r['sag']:.4f} | {100 * (r['sag'] / reference - 1):+.2f} % "
            f"| {100 * (r['sag'] / limit - 1):+.3f} % | {order} | {r['iterations']} "
            f"| {r['setup']:.2f} | {r['wall']:.2f} |"
        )


if __name__ == "__main__":
    main()
