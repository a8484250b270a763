"""Linear solvers of the FEM step, side by side: ms per implicit-Euler step and tip error.

Run single-threaded BLAS, as measured on this kind of machine (mixing BLAS threads on 2 cores makes
timings swing by 10×):

    OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/fem_solvers.py [--quick]

Cases: a cantilever (0.3 × 0.06 × 0.05 m, E = 5e5 Pa, ν = 0.45, h = 0.01 s)
at ~900 and ~5000 nodes, and the Trunk (tapered cylinder, E = 3 MPa, 42 g). Each solver
runs the same steps from rest under gravity; the tip error is the largest distance
between its tip trajectory and the exact reference (SuperLU), so a fast-but-wrong solver
shows up. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from softproxy_bench.backends.fem import FEMSimulation, Material, TetMesh, available_solvers


def cases(quick: bool) -> list[tuple[str, TetMesh, Material, tuple[float, float, float]]]:
    beam = Material(young=5e5, poisson=0.45, density=1000.0)
    trunk = TetMesh.tapered_cylinder(0.195, 0.013, 0.005)
    out = [
        ("cantilever", TetMesh.box((0.3, 0.06, 0.05), (20, 6, 5)), beam, (0.0, 0.0, -9.81)),
        ("trunk", trunk, Material(3e6, 0.3, 0.042 / trunk.volumes().sum()), (0.0, -9.81, 0.0)),
    ]
    if not quick:
        out.append(
            ("cantilever", TetMesh.box((0.3, 0.06, 0.05), (40, 10, 10)), beam, (0.0, 0.0, -9.81))
        )
    return out


def run(mesh: TetMesh, material: Material, gravity, solver: str, steps: int):
    """Ms per step (mean over all steps), the (steps, 3) tip trajectory, m, and ms for a
    30-row compliance H A⁻¹ Hᵀ in the step after (z rows of 30 free nodes)."""
    fixed = mesh.nodes[:, 0] < 1e-9
    sim = FEMSimulation(mesh, material, fixed=fixed, gravity=gravity, solver=solver)
    tip = int(np.argmax(mesh.nodes[:, 0]))
    trajectory = np.empty((steps, 3))
    start = time.perf_counter()
    for k in range(steps):
        sim.step()
        trajectory[k] = sim.positions[tip]
    step_ms = 1e3 * (time.perf_counter() - start) / steps
    rows = np.random.default_rng(0).choice(np.flatnonzero(~fixed), 30, replace=False)
    H = np.zeros((30, 3 * mesh.n_nodes))
    H[np.arange(30), 3 * rows + 2] = 1.0
    system = sim.begin_step()
    start = time.perf_counter()
    system.compliance(H)
    return step_ms, trajectory, 1e3 * (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the ~5000-node case")
    parser.add_argument("--steps", type=int, default=20, help="steps per run (default 20)")
    parser.add_argument("--solvers", nargs="*", default=None, help="default: all installed")
    args = parser.parse_args()
    solvers = args.solvers or list(available_solvers())
    print(
        "| case | nodes | solver | ms / step | tip error vs exact (mm) | relative "
        "| W 30 rows (ms) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, mesh, material, gravity in cases(args.quick):
        # Warm-up (imports, caches), then the exact reference.
        run(mesh, material, gravity, "superlu", 2)
        ref = run(mesh, material, gravity, "superlu", args.steps)
        reference = ref[1]
        sag = np.linalg.norm(reference - mesh.nodes[int(np.argmax(mesh.nodes[:, 0]))], axis=1).max()
        for solver in solvers:
            ms, trajectory, w_ms = (
                ref if solver == "superlu" else run(mesh, material, gravity, solver, args.steps)
            )
            error = np.linalg.norm(trajectory - reference, axis=1).max()
            print(
                f"| {name} | {mesh.n_nodes} | {solver} | {ms:.1f} | {1e3 * error:.2e} | "
                f"{error / sag:.1e} | {w_ms:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
