"""Real-time factor of every environment ID × backend at dt = 0.01, 0.02, 0.03 s.

Prints a markdown table in the layout of the paper's speed table. Runs pinned to one core
with single-threaded BLAS. The Trunk runs a scripted push that keeps the trunk pressing
the cube, the configuration with the most contacts.

    python benchmarks/rtf.py [--steps N] [--repeats R] [--ids ID ...] [--env-kwargs JSON]

``--env-kwargs '{"n_segments": 8}'`` passes task keywords to every env (the Trunk proxy
with its former 8 segments per half, say).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import time

import gymnasium as gym
import numpy as np
from softproxy_bench.tasks.multigait import GAIT

from softproxy_bench import registry

DTS = (0.01, 0.02, 0.03)
# The paper's figures (2017 quad-core laptop), same layout.
PAPER = {
    "Trunk-Proxy-v0": (0.62, 1.33, 1.96),
    "Trunk-FEM-v0": (0.22, 0.49, 0.72),
    "Multigait-Proxy-v0": (0.57, 1.06, 1.51),
    "Multigait-FEM-v0": (0.002, 0.004, 0.006),
}


def scripted_action(robot: str, shape: tuple[int, ...], k: int) -> np.ndarray:
    """Trunk: curl slowly toward the cube (+z) and keep pressing it; Multigait: walk the
    gait; others: zero.

    On the proxy the +z pre-curvatures grow; on the FEM the +z cables (long 1, short 5)
    pull more and more while the others stay at zero stroke.
    """
    action = np.zeros(shape, dtype=np.float32)
    bend = min(1.0, 0.2 + 0.02 * k)
    if robot == "Trunk" and shape == (5,):
        action[:] = (0.0, bend, 0.0, bend, 1.0)
    elif robot == "Trunk" and shape == (9,):
        action[:] = -1.0
        action[[1, 5]] = -1.0 + bend
        action[8] = 1.0
    elif robot == "Multigait" and shape == (3,):
        action[:] = GAIT[k % len(GAIT)]
    return action


def measure(env_id: str, backend: str, dt: float, steps: int, repeats: int, **env_kwargs) -> float:
    """Best-of-``repeats`` RTF (simulated time / wall time) over ``steps`` env steps; NaN
    where the backend refuses this dt (beyond its stability limit)."""
    try:
        env = gym.make(env_id, backend=backend, dt=dt, **env_kwargs).unwrapped
    except ValueError as err:
        print(f"<!-- {env_id} {backend} dt = {dt}: {err} -->")
        return float("nan")
    robot = env.task.robot
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        actions = [scripted_action(robot, env.action_space.shape, k) for k in range(steps)]
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        wall = time.perf_counter() - start
        best = max(best, steps * env.task.control_dt / wall)
    env.close()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--fem-steps", type=int, default=10, help="env steps for FEM IDs")
    parser.add_argument("--ids", nargs="+", help="only these environment IDs (default: all)")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="task keywords, JSON")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    header = "| model | backend | " + " | ".join(f"dt = {dt} s" for dt in DTS) + " | paper |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for env_id, (task, fidelity) in registry.env_ids().items():
        if args.ids and env_id not in args.ids:
            continue
        for backend in registry.backend_names(fidelity, registry.task_design(task)):
            steps, repeats = (
                (args.fem_steps, 1) if fidelity == "fem" else (args.steps, args.repeats)
            )
            rtf = [measure(env_id, backend, dt, steps, repeats, **args.env_kwargs) for dt in DTS]
            paper = " / ".join(str(v) for v in PAPER.get(env_id, ())) or "—"
            print(
                f"| {env_id} | {backend} | "
                + " | ".join("refused" if math.isnan(r) else f"{r:.3g}" for r in rtf)
                + f" | {paper} |"
            )


if __name__ == "__main__":
    main()
