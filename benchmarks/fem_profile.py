"""Where a Trunk-FEM-v0 step's time goes, its RTF beside the MuJoCo proxy, and peak memory.

Runs the benchmark's contact-rich scripted push (the trunk's +z cables curl it into the cube)
on one core with single-threaded BLAS/MKL and prints markdown tables.

    python benchmarks/fem_profile.py [--steps N] [--dt DT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import cProfile
import pstats
import resource
import time

import gymnasium as gym

import softproxy_bench  # noqa: F401
from softproxy_bench.bench.measure import speed_action

# (label, module file, function): the phases of CableRobot._substep.
PHASES = (
    ("assemble + factor + free motion", "fem/integrator.py", "begin_step"),
    ("gather constraint rows", "fem/cable_robot.py", "_gather"),
    ("compliance W = h H A⁻¹ Hᵀ", "fem/pgs_constraints.py", "compliance"),
    ("… of which responses A⁻¹ Hᵀ (cached per contact DOF)", "fem/integrator.py", "response"),
    ("projected Gauss–Seidel", "fem/pgs_constraints.py", "solve_pgs"),
    ("commit", "fem/integrator.py", "commit"),
)


def cumulative(stats: dict, filename: str, function: str) -> float:
    """Cumulative seconds spent in ``function`` of ``filename`` (cProfile's stats)."""
    return sum(
        entry[3]
        for (path, _, name), entry in stats.items()
        if name == function and path.endswith(filename)
    )


def run(env_id: str, dt: float, steps: int, profile: cProfile.Profile | None) -> float:
    """RTF of ``steps`` scripted env steps after 3 warm-up steps (contact established)."""
    env = gym.make(env_id, dt=dt).unwrapped
    env.reset(seed=0)
    shape = env.action_space.shape
    for k in range(3):
        env.step(speed_action("Trunk", shape, k))
    start = time.perf_counter()
    if profile:
        profile.enable()
    for k in range(3, 3 + steps):
        env.step(speed_action("Trunk", shape, k))
    if profile:
        profile.disable()
    return steps * env.task.control_dt / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4, help="env steps measured")
    parser.add_argument("--dt", type=float, default=0.01, help="simulation step, s")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    fem_rtf = run("Trunk-FEM-v0", args.dt, args.steps, None)
    proxy_rtf = run("Trunk-Proxy-v0", args.dt, 10 * args.steps, None)
    profile = cProfile.Profile()
    run("Trunk-FEM-v0", args.dt, args.steps, profile)
    stats = pstats.Stats(profile).stats
    substeps = args.steps * round(0.3 / args.dt)
    total = cumulative(stats, "fem/cable_robot.py", "_substep")
    print(f"| model | RTF at dt = {args.dt} s |\n|---|---|")
    print(f"| Trunk-FEM-v0 (fem) | {fem_rtf:.3g} |\n| Trunk-Proxy-v0 (mujoco) | {proxy_rtf:.3g} |")
    print(f"| proxy / FEM | {proxy_rtf / fem_rtf:.0f}× |\n")
    print("| phase of a FEM step | ms per step | share |\n|---|---|---|")
    for label, filename, function in PHASES:
        seconds = cumulative(stats, filename, function)
        print(f"| {label} | {1e3 * seconds / substeps:.2f} | {seconds / total:.0%} |")
    print(f"| total (profiled) | {1e3 * total / substeps:.2f} | 100% |\n")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(f"peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
