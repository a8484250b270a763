"""Fuzz the proxy IDs with random and bang-bang actions and look at the physics.

For every proxy ID × backend, ``--steps`` env steps of uniform random actions and as many
of bang-bang ones (each component ±1 at random), in episodes of the ID's time limit.
Prints a markdown table per (ID, backend, actions): episodes, divergences flagged (and
their reasons), the deepest body surface under the floor and inside an object, the
deepest object corner under the floor (m, measured at each step's end), the fastest
object over a step, and the episodes whose object ends farther than ``--reach`` from its
start in the floor plane.

With ``--fem-episodes N`` the first N episodes of each (ID, backend, actions) are played
again, action for action, on the task's FEM ID (``command="configuration"``, open loop), at
each time step of ``--fem-dt`` (s; the FEM's default step alone if not given). A second
table pairs each model with the FEM at the first of those steps, episode by episode: how
often one's object went beyond ``--reach`` where the other's did not, in both directions,
the spread of the difference of their objects' displacements, and how often the model's
went farther than the FEM's by more than ``--reach`` / 2 (mm in the table). A cube pushed
over a floor is chaotic (a tip over a corner or not), so two faithful models disagree on
some episodes; the FEM at a second time step measures how many its own discretization
does, the yardstick for a proxy's disagreement. ``--json FILE`` writes every episode's
displacements.

    python benchmarks/fuzz.py [--steps N] [--ids ID ...] [--backends B ...] [--reach M]
        [--fem-episodes N] [--fem-dt DT ...] [--actions random|bang-bang ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import collections
import json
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
    fem_dts: tuple[float | None, ...] = (None,),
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
    played: list[tuple[list[np.ndarray], float]] = []  # per episode: actions, object displacement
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
        moved = _displacement(sim, scene, starts)
        stats["beyond_reach"] += int(moved > reach)
        played.append((actions, moved))
    env.close()
    displacements = {"proxy": [moved for _, moved in played[:fem_episodes]]}
    if fem_id is not None and scene.objects:
        for dt in fem_dts:
            displacements[f"fem dt={dt or 'default'}"] = [
                _displacement_on(fem_id, seed, actions, dt)
                for seed, (actions, _) in enumerate(played[:fem_episodes])
            ]
    return dict(
        episodes=episode,
        steps=done,
        wall=time.perf_counter() - start,
        **stats,
        reasons=dict(reasons),
        **worst,
        displacements=displacements,
    )


def _displacement(sim, scene, starts: dict[str, np.ndarray]) -> float:
    """The largest distance, m, an object has moved from its start in the floor plane."""
    plane = _floor_plane(scene)
    return max(
        (float(np.linalg.norm((sim.object_pose(n)[:3] - s) @ plane)) for n, s in starts.items()),
        default=0.0,
    )


def _displacement_on(fem_id: str, seed: int, actions, dt: float | None) -> float:
    """:func:`_displacement` at the end of ``actions`` played open loop
    (``command="configuration"``) on the FEM from reset ``seed``, at time step ``dt``, s
    (None: the FEM's default)."""
    env = gym.make(fem_id, command="configuration", **({} if dt is None else {"dt": dt}))
    env.reset(seed=seed)
    sim, scene = env.unwrapped.simulation, env.unwrapped.task.scene
    starts = {obj.name: sim.object_pose(obj.name)[:3].copy() for obj in scene.objects}
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    moved = _displacement(sim, scene, starts)
    env.close()
    return moved


def paired_rows(displacements: dict[str, list[float]], reach: float) -> list[str]:
    """Markdown rows pairing every model with the first FEM entry of ``displacements``
    (model name → per-episode object displacement, m), episode by episode: how often
    each went beyond ``reach`` where the other did not, the spread of the difference, and
    the episodes whose object went farther than the FEM's by more than ``reach`` / 2."""
    names = [n for n in displacements if n.startswith("fem")]
    if not names:
        return []
    reference = np.asarray(displacements[names[0]])
    rows = []
    for name, values in displacements.items():
        if name == names[0]:
            continue
        d = np.asarray(values)
        far, ref_far = d > reach, reference > reach
        farther = (d - reference) * 1e3
        diff = np.abs(farther)
        rows.append(
            f"| {name} | {names[0]} | {len(d)} | {int(far.sum())} | {int(ref_far.sum())} | "
            f"{int((far & ~ref_far).sum())} | {int((ref_far & ~far).sum())} | "
            f"{np.median(diff):.0f} | {np.percentile(diff, 90):.0f} | "
            f"{int((farther > 500 * reach).sum())} | {farther.max():.0f} |"
        )
    return rows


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
    parser.add_argument(
        "--fem-dt",
        type=float,
        nargs="*",
        default=None,
        help="s, the FEM's time steps for the replays (default: its own alone)",
    )
    parser.add_argument(
        "--actions", nargs="*", default=["random", "bang-bang"], choices=["random", "bang-bang"]
    )
    parser.add_argument("--json", default=None, help="write every episode's displacements here")
    args = parser.parse_args()
    fem_dts = tuple(args.fem_dt) if args.fem_dt else (None,)
    paired, dumped = [], {}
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
            for mode in args.actions:
                fem_id = registry.env_id(task, "fem") if args.fem_episodes else None
                r = fuzz(
                    env_id,
                    backend,
                    mode,
                    args.steps,
                    args.reach,
                    fem_id,
                    args.fem_episodes,
                    fem_dts,
                )
                print(
                    f"| {env_id} | {backend} | {mode} | {r['steps']} | {r['episodes']} | "
                    f"{r.get('diverged', 0)} | {r.get('beyond_reach', 0)} | "
                    f"{1e3 * r['floor']:.1f} | {1e3 * r['inside']:.1f} | "
                    f"{1e3 * r['object_floor']:.1f} | {r['object_speed']:.2f} | {r['wall']:.0f} |",
                    flush=True,
                )
                for reason, count in r["reasons"].items():
                    print(f"<!-- {env_id} {backend} {mode}: {count} × {reason} -->", flush=True)
                label = f"{env_id} {backend} {mode}"
                dumped[label] = r["displacements"]
                rows = paired_rows(r["displacements"], args.reach)
                paired += [f"| {label} | {row[2:]}" for row in rows]
    if paired:
        print(
            f"\nPaired with the FEM, episode by episode (objects beyond {args.reach} m; the "
            "difference of the two objects' displacements, mm):\n\n"
            "| ID, backend, actions | model | against | episodes | model beyond | against beyond | "
            "model only | against only | median diff | 90th pct diff | "
            f"model farther by > {500 * args.reach:.0f} | most farther |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|"
        )
        print("\n".join(paired), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dumped, f, indent=1)


if __name__ == "__main__":
    main()
