"""Fuzz the proxy IDs with random and bang-bang actions and look at the physics.

For every proxy ID × backend, ``--steps`` env steps of uniform random actions and as many
of bang-bang ones (each component ±1 at random), in episodes of the ID's time limit.
Prints a markdown table per (ID, backend, actions): episodes, divergences flagged (and
their reasons), the deepest body surface under the floor and inside an object, the
deepest object corner under the floor (m, measured at each step's end), the fastest
object over a step, and the episodes whose object ends farther than ``--reach`` from its
start in the floor plane.

With ``--fem-episodes N`` the first N episodes of each (ID, backend, actions) are played
again, action for action, on the task's FEM ID (``command="configuration"``, open loop):
the comment under the table counts the episodes whose object went beyond ``--reach`` on
the proxy but not on the FEM.

    python benchmarks/fuzz.py [--steps N] [--ids ID ...] [--backends B ...] [--reach M]
        [--fem-episodes N]
"""

from __future__ import annotations

import argparse
import collections
import time

import gymnasium as gym
import numpy as np

from softproxy_bench import registry
from softproxy_bench.watchdog import box_corners, box_distances, floor_heights, state_point_radii


def fuzz(
    env_id: str,
    backend: str,
    mode: str,
    steps: int,
    reach: float,
    fem_id: str | None = None,
    fem_episodes: int = 0,
) -> dict:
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
    played: list[tuple[list[np.ndarray], bool]] = []  # per episode: actions, object beyond reach
    while done < steps:
        env.reset(seed=episode)
        episode += 1
        sim = unwrapped.simulation
        starts = {obj.name: sim.object_pose(obj.name)[:3].copy() for obj in scene.objects}
        actions = []
        for _ in range(env.spec.max_episode_steps or 20):
            shape = env.action_space.shape
            action = rng.uniform(-1, 1, shape) if mode == "random" else rng.choice([-1, 1], shape)
            actions.append(action.astype(np.float32))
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
        beyond = any(
            np.linalg.norm((sim.object_pose(obj.name)[:3] - starts[obj.name]) @ _floor_plane(scene))
            > reach
            for obj in scene.objects
        )
        stats["beyond_reach"] += int(beyond)
        played.append((actions, beyond))
    env.close()
    if fem_id is not None and scene.objects:
        for seed, (actions, beyond) in enumerate(played[:fem_episodes]):
            fem_beyond = _beyond_reach_on(fem_id, seed, actions, reach)
            stats["fem_episodes"] += 1
            stats["fem_beyond_reach"] += int(fem_beyond)
            stats["beyond_fem"] += int(beyond and not fem_beyond)
    return dict(
        episodes=episode,
        steps=done,
        wall=time.perf_counter() - start,
        **stats,
        reasons=dict(reasons),
        **worst,
    )


def _beyond_reach_on(fem_id: str, seed: int, actions, reach: float) -> bool:
    """Whether an object ends farther than ``reach`` from its start in the floor plane when
    the FEM plays ``actions`` open loop (``command="configuration"``) from reset ``seed``."""
    env = gym.make(fem_id, command="configuration")
    env.reset(seed=seed)
    sim, scene = env.unwrapped.simulation, env.unwrapped.task.scene
    starts = {obj.name: sim.object_pose(obj.name)[:3].copy() for obj in scene.objects}
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    moved = [(sim.object_pose(n)[:3] - start) @ _floor_plane(scene) for n, start in starts.items()]
    env.close()
    return any(np.linalg.norm(m) > reach for m in moved)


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
    parser.add_argument(
        "--fem-episodes",
        type=int,
        default=0,
        help="replay this many episodes' actions on the FEM ID (with objects only)",
    )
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
                fem_id = registry.env_id(task, "fem") if args.fem_episodes else None
                r = fuzz(env_id, backend, mode, args.steps, args.reach, fem_id, args.fem_episodes)
                print(
                    f"| {env_id} | {backend} | {mode} | {r['steps']} | {r['episodes']} | "
                    f"{r.get('diverged', 0)} | {r.get('beyond_reach', 0)} | "
                    f"{1e3 * r['floor']:.1f} | {1e3 * r['inside']:.1f} | "
                    f"{1e3 * r['object_floor']:.1f} | {r['object_speed']:.2f} | {r['wall']:.0f} |",
                    flush=True,
                )
                if r.get("fem_episodes"):
                    print(
                        f"<!-- {env_id} {backend} {mode}: of its first {r['fem_episodes']} "
                        f"episodes replayed on the FEM, the object went beyond reach on the "
                        f"proxy {r.get('beyond_fem', 0)} times where the "
                        f"FEM's did not; the FEM's went beyond {r.get('fem_beyond_reach', 0)} "
                        f"times -->",
                        flush=True,
                    )
                for reason, count in r["reasons"].items():
                    print(f"<!-- {env_id} {backend} {mode}: {count} × {reason} -->", flush=True)


if __name__ == "__main__":
    main()
