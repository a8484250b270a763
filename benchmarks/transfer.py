"""Transfer of a proxy strategy to the Trunk FEM: closed loop (inverse QP) against open loop.

For each seeded goal: the policy's own episode on the proxy (its final cube–goal distance
d_proxy and its actions), the same actions played open loop on the FEM
(``Trunk-FEM-v0 command="configuration"``), and the policy run through
``Trunk-Transfer-v0`` (closed loop). Prints a markdown table: success (cube within the
task's 8 mm), median and mean final distance, the gap |d_FEM − d_proxy| / length (median),
the mean tracking error, and the wall time; then the closed loop's time per FEM step and
its QP share.

    python benchmarks/transfer.py [--policy scripted|shipped] [--episodes N] [--seed S]
        [--kp K] [--realign-every K] [--json PATH]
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

PROXY_ID, FEM_ID, TRANSFER_ID = "Trunk-Proxy-v0", "Trunk-FEM-v0", "Trunk-Transfer-v0"


def policy_for(name: str, env: gym.Env):
    agent = registry.load_agent("scripted" if name == "scripted" else "sb3-ppo")
    return agent.policy(env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", choices=("scripted", "shipped"), default="shipped")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--kp", type=float, default=0.3)
    parser.add_argument("--realign-every", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    policy = policy_for(args.policy, gym.make(PROXY_ID))
    length = registry.load_task("trunk").characteristic_length
    rows: dict[str, list[dict]] = {"proxy": [], "open loop": [], "closed loop": []}
    walls = dict.fromkeys(rows, 0.0)
    for k in range(args.episodes):
        seed = args.seed + k
        start = time.perf_counter()
        proxy = proxy_episode(PROXY_ID, policy, seed)
        walls["proxy"] += time.perf_counter() - start
        start = time.perf_counter()
        rows["open loop"].append(open_loop_episode(FEM_ID, proxy.pop("actions"), seed))
        walls["open loop"] += time.perf_counter() - start
        rows["proxy"].append(proxy)
        start = time.perf_counter()
        rows["closed loop"].append(
            closed_loop_episode(
                TRANSFER_ID, policy, seed, kp=args.kp, realign_every=args.realign_every
            )
        )
        walls["closed loop"] += time.perf_counter() - start
        print(
            f"<!-- seed {seed}: proxy {proxy['distance'] * 1e3:.1f} mm, open "
            f"{rows['open loop'][-1]['distance'] * 1e3:.1f} mm, closed "
            f"{rows['closed loop'][-1]['distance'] * 1e3:.1f} mm -->",
            flush=True,
        )
    d_proxy = np.array([r["distance"] for r in rows["proxy"]])
    print(
        f"\n{args.policy} policy, {args.episodes} goals (seeds {args.seed}…), Kp {args.kp}, "
        f"realignment every {args.realign_every} env step(s)\n"
    )
    print(
        "| run | success | median final distance (mm) | mean (mm) | median gap (% of length) "
        "| tracking error (mm) | wall s |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, results in rows.items():
        d = np.array([r["distance"] for r in results])
        success = np.mean([r["success"] for r in results])
        gap = "–" if name == "proxy" else f"{np.median(np.abs(d - d_proxy)) / length:.1%}"
        track = [r["tracking_error"] for r in results if "tracking_error" in r]
        track_text = f"{np.nanmean(track) * 1e3:.2f}" if track else "–"
        print(
            f"| {name} | {success:.0%} | {np.median(d) * 1e3:.1f} | {np.mean(d) * 1e3:.1f} | "
            f"{gap} | {track_text} | {walls[name]:.0f} |"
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
