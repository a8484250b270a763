"""Peers: MuJoCo's 3-D flex against the FEM core, PyElastica's Cosserat rod against the proxies.

    OPENBLAS_NUM_THREADS=1 taskset -c 1 python benchmarks/peers.py [--quick] [--out PATH]

One core (BLAS, MKL and numba single-threaded; MuJoCo and pybullet step on one thread).
The measurement is :mod:`softproxy_bench.bench.peers` (the settings, sources and
definitions are its docstring), the one the paper suite's ``peers`` record takes; this
script prints its tables. ``--quick`` drops the finest resolutions: about 1 min against
2–3 min, of which some 30 s are the first compilation of PyElastica's numba kernels.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import datetime
import platform
import sys
import time
from importlib.metadata import version
from pathlib import Path

import mujoco
import numpy as np

from softproxy_bench.bench.peers import (
    CFL,
    GRIDS,
    KAPPA,
    KAPPA_RATE,
    PROXY_SEGMENTS,
    ROD_DAMPING,
    ROD_ELEMENTS,
    arc_lines,
    arcs,
    cantilever,
    cantilever_lines,
)


def cpu_name() -> str:
    """The processor's model name (Linux), else the machine type."""
    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.exists() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="drop the finest resolutions")
    parser.add_argument("--out", type=Path, help="also write the tables to this markdown file")
    args = parser.parse_args()
    start = time.perf_counter()
    grids = GRIDS[:2] if args.quick else GRIDS
    segments = PROXY_SEGMENTS[:2] if args.quick else PROXY_SEGMENTS
    elements = ROD_ELEMENTS[:1] if args.quick else ROD_ELEMENTS
    part1 = cantilever_lines(cantilever(grids))
    part2 = arc_lines(arcs(segments, elements))
    cpu = cpu_name()
    command = "python benchmarks/peers.py" + "".join(f" {a}" for a in sys.argv[1:])
    if os.nice(0) > 0:
        command = f"nice -n {os.nice(0)} {command}"
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) == 1:
        command = f"taskset -c {cores[0]} {command}"
    command = f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']} {command}"
    header = [
        "# Peers: MuJoCo's 3-D flex against the FEM core, PyElastica's rod against the proxies",
        "",
        f"`{command}`, {datetime.date.today().isoformat()}, "
        f"{cpu}, {os.cpu_count()} cores shared with other jobs (timings ±20–50 % between "
        f"runs: compare within this run), one thread each; mujoco {mujoco.__version__}, "
        f"pybullet {version('pybullet')}, pyelastica {version('pyelastica')}, numpy "
        f"{np.__version__}. The settings, the sources and the definitions are in the "
        "script's docstring; in short:",
        "",
        "- **Cantilever** 0.3 × 0.03 × 0.03 m, E = 1e7 Pa, ν = 0.3, ρ = 1000 kg/m³, clamped "
        "at x = 0, gravity −z. FEM: `solve_static`; flex: quasi-static implicit steps of 1 s "
        "(cross-checked against a dynamic settling below), the body's weight lumped "
        "consistently on its nodes (flexcomp's own masses in their own column). Speed: "
        "dynamics from rest at dt = 0.01 s (stable for both): the FEM's Rayleigh (0.1 1/s, "
        "0.1 s), PARDISO, refactored every step; the flex's damping 0.1 s, Newton solver. "
        "Rows of one node count share the node grid: P1 tets, P2 tets "
        '(half as many cells per axis), flex `dof="full"` (linear tets on the vertices) and flex '
        '`dof="quadratic"` (27-node hexahedra, `cellcount` half the grid).',
        "- **Arc** L = 0.1 m, r = 0.01 m, E = 3e6 Pa, ρ = 1000 kg/m³, clamped, weightless, "
        f"rest curvature κ = {KAPPA:g} 1/m toward +y ramped at {KAPPA_RATE:g} 1/(m·s): a "
        "single-beam proxy design on each backend against a PyElastica Cosserat rod "
        f"(PositionVerlet at dt = {CFL} ℓ/√(E/ρ), damped at {ROD_DAMPING:g} 1/s). RTF = "
        "simulated time / wall time of stepping.",
        "",
        "## 1. Cantilever sag and dynamics speed: flex against FEM",
        "",
    ]
    title = "## 2. Constant-curvature arc: PyElastica against the proxies"
    text = [*header, *part1, "", title, "", *part2, ""]
    text.append(f"Run time {time.perf_counter() - start:.0f} s.")
    print("\n".join(text))
    if args.out is not None:
        args.out.write_text("\n".join(text) + "\n")


if __name__ == "__main__":
    main()
