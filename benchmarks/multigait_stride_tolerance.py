"""The Multigait FEM's stride against its step's tolerance: one gait cycle at dt = 0.01 s.

    python benchmarks/multigait_stride_tolerance.py [--tol TOL ...] [--resolution R]

Runs ``GAIT`` (7 env steps of 0.6 s) from rest on ``Multigait-FEM-v0`` with the linearly
implicit step (``linear``, the default at this dt) and with implicit Euler solved by
Newton to each tolerance ``TOL`` (m, ``newton_tol``), and prints a markdown table of the
mass centre's forward distance per cycle, each against the tightest tolerance.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import gymnasium as gym
import numpy as np
from softproxy_bench.tasks.multigait import GAIT

import softproxy_bench  # noqa: F401


def cycle(tol: float | None, resolution: float) -> tuple[float, float, list[int]]:
    """(forward distance m, wall s, Newton iterations of each env step's last FEM step)."""
    options = {"resolution": resolution}
    if tol is not None:
        options.update(newton_tol=tol, max_newton=60)
    env = gym.make("Multigait-FEM-v0", max_episode_steps=len(GAIT), backend_options=options)
    env.reset(seed=0)
    sim = env.unwrapped.simulation
    start, iterations = time.perf_counter(), []
    for action in GAIT:
        *_, info = env.step(np.asarray(action, np.float32))
        if info.get("diverged"):
            raise RuntimeError(info["diverged_reason"])
        iterations.append(sim.newton_iterations)
    env.close()
    return info["forward_distance"], time.perf_counter() - start, iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tol", nargs="+", default=["linear", "1e-6", "1e-7"])
    parser.add_argument("--resolution", type=float, default=1.0, help="FEM mesh resolution")
    args = parser.parse_args()
    tols = [None if t == "linear" else float(t) for t in args.tol]
    rows = [(tol, *cycle(tol, args.resolution)) for tol in tols]
    reference = min(rows, key=lambda r: np.inf if r[0] is None else r[0])[1]
    print("| step | forward per cycle (mm) | against the tightest | Newton iterations | wall s |")
    print("|---|---|---|---|---|")
    for tol, forward, wall, iterations in rows:
        name = "linearly implicit" if tol is None else f"Newton, tolerance {tol:g} m"
        its = "–" if tol is None else f"{min(iterations)}–{max(iterations)}"
        gap = 100 * (forward / reference - 1)
        print(f"| {name} | {forward * 1e3:.4f} | {gap:+.2f} % | {its} | {wall:.0f} |")


if __name__ == "__main__":
    main()
