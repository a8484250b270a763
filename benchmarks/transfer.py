"""Transfer of a proxy strategy to the FEM: closed loop (inverse QP) against open loop.

For each seed: the policy's own episode on the proxy (its outcome d_proxy — the Trunk's
final cube–goal distance, the Multigait's forward distance — and its actions), the same
actions played open loop on the FEM (``{Robot}-FEM-v0 command="configuration"``), and
the policy run through ``{Robot}-Transfer-v0`` (closed loop). Prints a markdown table:
success (the Trunk's cube within the task's 8 mm), median and mean outcome, the gap
|d_FEM − d_proxy| / length (median), the FEM's outcome over the proxy's (median), the
mean tracking error, and the wall time; then the closed loop's time per FEM step and its
QP share.

    python benchmarks/transfer.py [--robot Trunk|Multigait] [--policy scripted|shipped]
        [--episodes N] [--seed S] [--kp K] [--realign-every K] [--smoothing A] [--json PATH]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench import registry
from softproxy_bench.transfer import closed_loop_episode, open_loop_episode, proxy_episode


def policy_for(name: str, env: gym.Env):
    agent = registry.load_agent("scripted" if name == "scripted" else "sb3-ppo")
    return agent.policy(env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", choices=("Trunk", "Multigait"), default="Trunk")
    parser.add_argument("--policy", choices=("scripted", "shipped"), default="shipped")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--kp", type=float, default=None, help="default: the task's")
    parser.add_argument("--realign-every", type=int, default=None, help="default: the task's")
    parser.add_argument("--smoothing", type=float, default=None, help="default: the task's")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    proxy_id, fem_id = f"{args.robot}-Proxy-v0", f"{args.robot}-FEM-v0"
    transfer_id = f"{args.robot}-Transfer-v0"
    task = registry.load_task(registry.transfer_ids()[transfer_id])
    policy = policy_for(args.policy, gym.make(proxy_id))
    length = task.characteristic_length
    options = {"kp": args.kp, "realign_every": args.realign_every, "smoothing": args.smoothing}
    rows: dict[str, list[dict]] = {"proxy": [], "open loop": [], "closed loop": []}
    walls = dict.fromkeys(rows, 0.0)
    for k in range(args.episodes):
        seed = args.seed + k
        start = time.perf_counter()
        proxy = proxy_episode(proxy_id, policy, seed)
        walls["proxy"] += time.perf_counter() - start
        start = time.perf_counter()
        rows["open loop"].append(open_loop_episode(fem_id, proxy.pop("actions"), seed))
        walls["open loop"] += time.perf_counter() - start
        rows["proxy"].append(proxy)
        start = time.perf_counter()
        rows["closed loop"].append(closed_loop_episode(transfer_id, policy, seed, **options))
        walls["closed loop"] += time.perf_counter() - start
        print(
            f"<!-- seed {seed}: {task.outcome_key} proxy {proxy['outcome'] * 1e3:.2f} mm, "
            f"open {rows['open loop'][-1]['outcome'] * 1e3:.2f} mm, closed "
            f"{rows['closed loop'][-1]['outcome'] * 1e3:.2f} mm -->",
            flush=True,
        )
    d_proxy = np.array([r["outcome"] for r in rows["proxy"]])
    print(
        f"\n{args.robot}, {args.policy} policy, {args.episodes} episodes (seeds {args.seed}…), "
        f"options {options} (None: the task's)\n"
    )
    print(
        f"| run | success | median {task.outcome_key} (mm) | mean (mm) | median gap "
        "(% of length) | FEM / proxy (median) | tracking error (mm) | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, results in rows.items():
        d = np.array([r["outcome"] for r in results])
        success = np.mean([r["success"] for r in results])
        gap = "–" if name == "proxy" else f"{np.median(np.abs(d - d_proxy)) / length:.1%}"
        ratio = "–" if name == "proxy" else f"{np.median(d / d_proxy):.0%}"
        track = [r["tracking_error"] for r in results if "tracking_error" in r]
        track_text = f"{np.nanmean(track) * 1e3:.2f}" if track else "–"
        print(
            f"| {name} | {success:.0%} | {np.median(d) * 1e3:.2f} | {np.mean(d) * 1e3:.2f} | "
            f"{gap} | {ratio} | {track_text} | {walls[name]:.0f} |"
        )
    closed = rows["closed loop"]
    fem_steps = sum(r["fem_steps"] for r in closed)
    qp = sum(r["qp_time"] for r in closed)
    statuses: dict[str, int] = {}
    for r in closed:
        for key, n in r["qp_statuses"].items():
            statuses[key] = statuses.get(key, 0) + n
    print(
        f"\nclosed loop: {walls['closed loop'] / fem_steps * 1e3:.1f} ms per FEM step "
        f"(proxy step included), of which QP {qp / fem_steps * 1e3:.2f} ms; env steps by "
        f"worst QP status {statuses}; diverged {sum(r['diverged'] for r in closed)}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"args": vars(args), "rows": rows, "walls": walls}, f, indent=1, default=float
            )


if __name__ == "__main__":
    main()
