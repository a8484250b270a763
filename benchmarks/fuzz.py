"""Fuzz the proxy IDs with random and bang-bang actions and look at the physics.

For every proxy ID × backend, ``--steps`` env steps of uniform random actions and as many
of bang-bang ones (each component ±1 at random), in episodes of the ID's time limit.
Prints a markdown table per (ID, backend, actions): episodes, divergences flagged (and
their reasons), the deepest body surface under the floor and inside an object, the
deepest object corner under the floor (m, measured at each step's end), the fastest
object over a step, and the episodes whose object ends farther than ``--reach`` from its
start in the floor plane.

    python benchmarks/fuzz.py [--steps N] [--ids ID ...] [--backends B ...] [--reach M]
"""

from __future__ import annotations

import argparse
import collections
import time

import gymnasium as gym
import numpy as np

from softproxy_bench import registry
from softproxy_bench.watchdog import box_corners, box_distances, floor_heights, state_point_radii


def fuzz(env_id: str, backend: str, mode: str, steps: int, reach: float) -> dict:
    env = gym.make(env_id, backend=backend)
    unwrapped = env.unwrapped
    task = unwrapped.task
    scene, radii = task.scene, state_point_radii(task.design)
    rng = np.random.default_rng(0 if mode == "random" else 1)
    stats = collections.Counter()
    worst = dict(floor=0.0, inside=0.0, object_floor=0.0, object_speed=0.0)
    reasons = collections.Counter()
    start = time.perf_counter()
    done, episode = 0, 0
    while done < steps:
        env.reset(seed=episode)
        episode += 1
        sim = unwrapped.simulation
        starts = {obj.name: sim.object_pose(obj.name)[:3].copy() for obj in scene.objects}
        for _ in range(env.spec.max_episode_steps or 20):
            shape = env.action_space.shape
            action = rng.uniform(-1, 1, shape) if mode == "random" else rng.choice([-1, 1], shape)
            before = {obj.name: sim.object_pose(obj.name)[:3].copy() for obj in scene.objects}
            _, _, terminated, truncated, info = env.step(action.astype(np.float32))
            done += 1
            if info["diverged"]:
                stats["diverged"] += 1
                reasons[info["diverged_reason"].split(" at t = ")[0]] += 1
                break
            points = sim.skeleton_points()
            if scene.floor is not None:
                heights = floor_heights(points, scene.floor.point, scene.floor.normal)
                worst["floor"] = max(worst["floor"], float((radii - heights).max()))
            for obj in scene.objects:
                pose = sim.object_pose(obj.name)
                speed = np.linalg.norm(pose[:3] - before[obj.name]) / unwrapped.task.control_dt
                worst["object_speed"] = max(worst["object_speed"], float(speed))
                inside = float((radii - box_distances(obj, pose, points)).max())
                worst["inside"] = max(worst["inside"], inside)
                if scene.floor is not None:
                    corner = floor_heights(
                        box_corners(obj, pose), scene.floor.point, scene.floor.normal
                    )
                    worst["object_floor"] = max(worst["object_floor"], -float(corner.min()))
            if terminated or truncated or done >= steps:
                break
        for obj in scene.objects:
            moved = (sim.object_pose(obj.name)[:3] - starts[obj.name]) @ _floor_plane(scene)
            stats["beyond_reach"] += int(np.linalg.norm(moved) > reach)
    env.close()
    return dict(
        episodes=episode,
        steps=done,
        wall=time.perf_counter() - start,
        **stats,
        reasons=dict(reasons),
        **worst,
    )


def _floor_plane(scene) -> np.ndarray:
    """(3, 2) an orthonormal basis of the floor plane (or of the plane normal to gravity)."""
    normal = np.asarray(scene.floor.normal if scene.floor is not None else scene.gravity, float)
    normal = normal / np.linalg.norm(normal)
    basis = np.linalg.svd(np.eye(3) - np.outer(normal, normal))[0][:, :2]
    return basis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000, help="env steps per action mode")
    parser.add_argument("--ids", nargs="*", default=None)
    parser.add_argument("--backends", nargs="*", default=None)
    parser.add_argument("--reach", type=float, default=0.3, help="m, see the module docstring")
    args = parser.parse_args()
    print(
        "| ID | backend | actions | steps | episodes | diverged | object > reach | "
        "robot under floor mm | robot in object mm | object under floor mm | "
        "object speed m/s | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for env_id, (task, fidelity) in registry.env_ids().items():
        if fidelity != "proxy" or (args.ids and env_id not in args.ids):
            continue
        for backend in registry.backend_names("proxy", registry.task_design(task)):
            if args.backends and backend not in args.backends:
                continue
            for mode in ("random", "bang-bang"):
                r = fuzz(env_id, backend, mode, args.steps, args.reach)
                print(
                    f"| {env_id} | {backend} | {mode} | {r['steps']} | {r['episodes']} | "
                    f"{r.get('diverged', 0)} | {r.get('beyond_reach', 0)} | "
                    f"{1e3 * r['floor']:.1f} | {1e3 * r['inside']:.1f} | "
                    f"{1e3 * r['object_floor']:.1f} | {r['object_speed']:.2f} | {r['wall']:.0f} |",
                    flush=True,
                )
                for reason, count in r["reasons"].items():
                    print(f"<!-- {env_id} {backend} {mode}: {count} × {reason} -->", flush=True)


if __name__ == "__main__":
    main()
