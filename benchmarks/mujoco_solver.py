"""MuJoCo solver and contact settings on the Trunk push: speed and accuracy of each
variant.

Each variant is the shipped Trunk-Proxy-v0 MuJoCo model with one setting changed, run on
the speed workload's push (``softproxy_bench.bench.measure.speed_action``: the trunk keeps
pressing the cube, 15 s). Speed: RTF of the env steps in process time on one pinned core,
best of interleaved rounds (the machine is shared: compare within one run). Accuracy: the
largest distance, over the push, of the cube's centre and of the trunk's tip from their
paths in the converged reference (Newton tolerance 1e-13). Prints a markdown table.

    python benchmarks/mujoco_solver.py [--steps N] [--repeats R] [--dt DT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import numpy as np
from softproxy_bench.backends.mujoco.simulation import MujocoProxy, build_spec

from softproxy_bench.bench.measure import speed_action

ISLAND = int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
# Collision bits of dynamic contacts, by geom type, giving the same pairs as the shipped
# explicit ones: the floor meets objects and spheres, objects meet all but spheres,
# capsules meet objects only.
DYNAMIC_BITS = {
    mujoco.mjtGeom.mjGEOM_PLANE: (1, 2 | 8),
    mujoco.mjtGeom.mjGEOM_BOX: (2, 1 | 2 | 4),
    mujoco.mjtGeom.mjGEOM_CAPSULE: (4, 2),
    mujoco.mjtGeom.mjGEOM_SPHERE: (8, 1),
}


def _options(**values) -> Callable[[MujocoProxy], None]:
    def apply(sim: MujocoProxy) -> None:
        for name, value in values.items():
            setattr(sim.model.opt, name, value)

    return apply


def _islands(sim: MujocoProxy) -> None:
    sim.model.opt.disableflags &= ~ISLAND


def _mujoco_defaults(sim: MujocoProxy) -> None:
    _islands(sim)
    sim.model.opt.tolerance = 1e-8


def _dynamic_contacts(sim: MujocoProxy) -> None:
    """The same contacts found by MuJoCo's broad phase instead of explicit pairs."""
    spec = build_spec(sim.design, sim.scene, sim.dt)
    for pair in list(spec.pairs):
        spec.delete(pair)
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = DYNAMIC_BITS[geom.type]
    sim.model = spec.compile()
    sim.data = mujoco.MjData(sim.model)


VARIANTS: dict[str, Callable[[MujocoProxy], None] | None] = {
    "shipped (pairs, islands off, tolerance 1e-10)": None,
    "islands on": _islands,
    "tolerance 1e-8 (MuJoCo's)": _options(tolerance=1e-8),
    "tolerance 1e-8, islands on (MuJoCo's defaults)": _mujoco_defaults,
    "tolerance 1e-6": _options(tolerance=1e-6),
    "at most 5 Newton iterations": _options(iterations=5),
    "dynamic contacts (broad phase)": _dynamic_contacts,
    "sparse Jacobian": _options(jacobian=mujoco.mjtJacobian.mjJAC_SPARSE),
    "elliptic cone (other friction model)": _options(cone=mujoco.mjtCone.mjCONE_ELLIPTIC),
    "CG solver": _options(solver=mujoco.mjtSolver.mjSOL_CG),
    "PGS solver": _options(solver=mujoco.mjtSolver.mjSOL_PGS),
}


def make(dt: float, variant: Callable[[MujocoProxy], None] | None):
    env = gym.make("Trunk-Proxy-v0", backend="mujoco", dt=dt).unwrapped
    if variant is not None:
        variant(env.simulation)
    return env


def push(env, steps: int, record: bool = False) -> tuple[float, np.ndarray]:
    """Process time (s) of the scripted push and, if ``record``, the (steps, 6) cube centre
    and trunk tip after each env step, m."""
    env.reset(seed=0)
    actions = [speed_action("Trunk", env.action_space.shape, k) for k in range(steps)]
    sim, path = env.simulation, []
    start = time.process_time()
    for action in actions:
        env.step(action)
        if record:
            path.append(np.concatenate([sim.object_pose("cube")[:3], sim.skeleton_points()[-1]]))
    return time.process_time() - start, np.array(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50, help="env steps of the push")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved timing rounds")
    parser.add_argument("--dt", type=float, default=0.01, help="simulation step, s")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    envs = {name: make(args.dt, variant) for name, variant in VARIANTS.items()}
    best = dict.fromkeys(envs, np.inf)
    for _ in range(args.repeats):
        for name, env in envs.items():
            best[name] = min(best[name], push(env, args.steps)[0])
    reference = make(args.dt, _options(tolerance=1e-13))
    _, converged = push(reference, args.steps, record=True)
    simulated = args.steps * reference.task.control_dt
    shipped = next(iter(envs))
    print(f"Trunk push, dt = {args.dt} s, {simulated:.0f} s simulated, best of {args.repeats}")
    print()
    print("| variant | RTF | × shipped | cube path off (mm) | tip path off (mm) |")
    print("|---|---|---|---|---|")
    for name, env in envs.items():
        path = push(env, args.steps, record=True)[1]
        cube = np.linalg.norm(path[:, :3] - converged[:, :3], axis=1).max() * 1e3
        tip = np.linalg.norm(path[:, 3:] - converged[:, 3:], axis=1).max() * 1e3
        rtf = simulated / best[name]
        print(f"| {name} | {rtf:.0f} | {best[shipped] / best[name]:.2f} | {cube:.2g} | {tip:.2g} |")


if __name__ == "__main__":
    main()
