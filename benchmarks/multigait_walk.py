"""How far the Multigait walks on each model: the paper's gait, its reverse, and μ = 0.

    python benchmarks/multigait_walk.py [--cycles N] [--dt DT] [--resolution R]

Runs ``GAIT`` (tasks.multigait) for N cycles of 7 env steps from rest on the MuJoCo and
pybullet proxies (the design's own, "nominal", and the shipped calibrated ones) and on
the FEM, and prints a markdown table of the body centre's forward distance (mm, over whole
cycles, so the shape is the resting one at both ends), per cycle, with the real-time
factor of the gait run (one core).
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
from softproxy_bench.tasks.multigait import GAIT

import softproxy_bench  # noqa: F401


def walk(env_id: str, sequence, cycles: int, **kwargs) -> tuple[float, float, float]:
    """(forward distance m, wall s, simulated s) over ``cycles`` cycles of ``sequence``."""
    steps = cycles * len(sequence)
    env = gym.make(env_id, max_episode_steps=steps, **kwargs)
    env.reset(seed=0)
    start = time.perf_counter()
    for k in range(steps):
        *_, info = env.step(np.asarray(sequence[k % len(sequence)], np.float32))
        if info.get("diverged"):
            raise RuntimeError(f"{env_id}: {info['diverged_reason']}")
    wall = time.perf_counter() - start
    env.close()
    return info["forward_distance"], wall, steps * 0.6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=1)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--resolution", type=float, default=1.0, help="FEM mesh resolution")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cases = {"gait": (GAIT, {}), "reversed": (GAIT[::-1], {}), "μ = 0": (GAIT, {"friction": 0.0})}
    models = {
        "proxy (mujoco, nominal)": (
            "Multigait-Proxy-v0",
            {"backend": "mujoco", "params": "nominal"},
        ),
        "proxy (mujoco, calibrated)": ("Multigait-Proxy-v0", {"backend": "mujoco"}),
        "proxy (pybullet, nominal)": (
            "Multigait-Proxy-v0",
            {"backend": "pybullet", "params": "nominal"},
        ),
        "proxy (pybullet, calibrated)": ("Multigait-Proxy-v0", {"backend": "pybullet"}),
        "FEM": ("Multigait-FEM-v0", {"backend_options": {"resolution": args.resolution}}),
    }
    print(f"dt = {args.dt} s, {args.cycles} cycle(s) of {len(GAIT)} steps of 0.6 s")
    print("| model | " + " | ".join(f"{c} (mm/cycle)" for c in cases) + " | RTF (gait) |")
    print("|---|" + "---|" * (len(cases) + 1))
    for name, (env_id, kwargs) in models.items():
        row, rtf = [], float("nan")
        for case, (sequence, extra) in cases.items():
            distance, wall, simulated = walk(
                env_id, sequence, args.cycles, dt=args.dt, **kwargs, **extra
            )
            row.append(f"{1e3 * distance / args.cycles:+.3f}")
            if case == "gait":
                rtf = simulated / wall
        print(f"| {name} | " + " | ".join(row) + f" | {rtf:.3g} |", flush=True)


if __name__ == "__main__":
    main()
