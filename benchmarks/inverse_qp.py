"""The inverse QP's solvers on recorded problems: time per solve, KKT residual, error.

Records the inverse problems (with their targets) of a transfer episode of
``Trunk-Transfer-v0`` (the scripted push, ``--env-steps`` env steps), then solves each with
every solver of :data:`softproxy_bench.inverse.QP_SOLVERS` at the default tolerance and
prints a markdown table: µs per solve (median, best of 3 per problem), failures, the
largest KKT residual (the QP's scaled units) and the largest gap between the effectors
its efforts reach and those of a reference solve (piqp at 1e-11; at 1e-12 it fails on
some), m. (The efforts themselves are not unique to the tolerance: pulling antagonists
together barely moves the effectors, and only the small regularization ε prices it.)

    python benchmarks/inverse_qp.py [--env-steps N] [--seed S]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import gymnasium as gym
import numpy as np

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench import inverse, registry, transfer

# The reference solve's tolerance: piqp at 1e-12 fails on some of these problems.
REFERENCE_TOLERANCE = 1e-11


def record(env_steps: int, seed: int) -> list:
    """(problem, targets) of every FEM step of a scripted transfer episode."""
    recorded = []
    solve = inverse.solve_inverse

    def recording(problem, targets, *args, **kwargs):
        recorded.append((problem, np.array(targets)))
        return solve(problem, targets, *args, **kwargs)

    transfer.solve_inverse = recording
    try:
        env = gym.make("Trunk-Transfer-v0")
        policy = registry.load_agent("scripted").policy(gym.make("Trunk-Proxy-v0"))
        obs, _ = env.reset(seed=seed)
        policy.reset(seed)
        for _ in range(env_steps):
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            if terminated or truncated:
                break
        env.close()
    finally:
        transfer.solve_inverse = solve
    return recorded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-steps", type=int, default=4)
    parser.add_argument("--seed", type=int, default=10_001)
    args = parser.parse_args()
    problems = record(args.env_steps, args.seed)
    references = [inverse.solve_inverse(p, t, tolerance=REFERENCE_TOLERANCE) for p, t in problems]
    print(f"{len(problems)} problems ({problems[0][0].actuator_free.size} efforts each)\n")
    print("| solver | µs per solve (median) | failed | max KKT residual | max effector gap m |")
    print("|---|---|---|---|---|")
    for solver in inverse.QP_SOLVERS:
        times, failed, kkt, error = [], 0, 0.0, 0.0
        for (problem, targets), reference in zip(problems, references, strict=True):
            best = np.inf
            for _ in range(3):
                start = time.perf_counter()
                solution = inverse.solve_inverse(problem, targets, solver=solver)
                best = min(best, time.perf_counter() - start)
            times.append(best)
            if solution.status == "failed":
                failed += 1
                continue
            kkt = max(kkt, solution.kkt_residual)
            if reference.status == "failed":
                continue
            gap = problem.effectors(solution.efforts) - problem.effectors(reference.efforts)
            error = max(error, float(np.abs(gap).max()))
        print(
            f"| {solver} | {np.median(times) * 1e6:.0f} | {failed} of {len(problems)} | "
            f"{kkt:.1e} | {error:.1e} |"
        )


if __name__ == "__main__":
    main()
