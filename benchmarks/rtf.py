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

from softproxy_bench import registry
from softproxy_bench.bench.measure import PAPER_RTF, SPEED_DTS, speed


def measure(env_id: str, backend: str, dt: float, steps: int, repeats: int, **env_kwargs) -> float:
    """Best-of-``repeats`` RTF over ``steps`` env steps of the speed workload
    (:func:`softproxy_bench.bench.measure.speed_action`); NaN where the backend refuses
    this dt (beyond its stability limit)."""
    try:
        return speed(env_id, backend, dt, steps, repeats, **env_kwargs)
    except ValueError as err:
        print(f"<!-- {env_id} {backend} dt = {dt}: {err} -->")
        return float("nan")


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
    header = "| model | backend | " + " | ".join(f"dt = {dt} s" for dt in SPEED_DTS) + " | paper |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for env_id, (task, fidelity) in registry.env_ids().items():
        if args.ids and env_id not in args.ids:
            continue
        for backend in registry.backend_names(fidelity, registry.task_design(task)):
            steps, repeats = (
                (args.fem_steps, 1) if fidelity == "fem" else (args.steps, args.repeats)
            )
            rtf = [
                measure(env_id, backend, dt, steps, repeats, **args.env_kwargs) for dt in SPEED_DTS
            ]
            paper = " / ".join(str(v) for v in PAPER_RTF.get(env_id, ())) or "—"
            print(
                f"| {env_id} | {backend} | "
                + " | ".join("refused" if math.isnan(r) else f"{r:.3g}" for r in rtf)
                + f" | {paper} |"
            )


if __name__ == "__main__":
    main()
