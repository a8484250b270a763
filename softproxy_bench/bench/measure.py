"""A suite's measurements, one record per robot beside its runs' records.

- ``speed``: the real-time factor (simulated time over wall time) of each of the robot's
  IDs × backends at the paper's time steps (:data:`SPEED_DTS`), under a scripted
  workload (:func:`speed_action`): the Trunk curls onto the cube and keeps pressing it,
  the configuration with the most contacts; the Multigait walks its gait. Best of
  ``speed_repeats`` runs of ``speed_steps`` env steps for a proxy, one run of
  ``speed_fem_steps`` for the FEM. A time step a backend refuses (beyond its stability
  limit) is recorded as refused, with the reason.
- ``calibration``: each proxy variant of the suite's error against the FEM, the mean
  surface-point distance (m) over the snapshots of the calibration trajectory and of the
  held-out one (:func:`softproxy_bench.calibration.proxy_errors`), against the references
  the backend's shipped record was fitted to.
- ``peers`` (once per suite): MuJoCo's 3-D flex against the FEM core on a cantilever, and
  PyElastica's Cosserat rod against the proxies on a constant-curvature arc
  (:mod:`softproxy_bench.bench.peers`), at the budget's ``peers_*`` sizes.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import calibration, registry
from softproxy_bench.bench.episodes import task_name
from softproxy_bench.bench.suite import MeasureConfig

__all__ = ["PAPER_RTF", "SPEED_DTS", "measure", "speed", "speed_action"]

#: The time steps of the paper's speed table, s.
SPEED_DTS = (0.01, 0.02, 0.03)
#: The paper's real-time factors at :data:`SPEED_DTS` (SOFA on a 2017 quad-core laptop).
PAPER_RTF = {
    "Trunk-Proxy-v0": (0.62, 1.33, 1.96),
    "Trunk-FEM-v0": (0.22, 0.49, 0.72),
    "Multigait-Proxy-v0": (0.57, 1.06, 1.51),
    "Multigait-FEM-v0": (0.002, 0.004, 0.006),
}


def speed_action(robot: str, shape: tuple[int, ...], k: int) -> np.ndarray:
    """The speed workload's action at env step ``k``. Trunk: curl slowly toward the cube
    (+z) and keep pressing it (on the FEM's cable actions, the +z cables, long 1 and short
    5, pull more and more while the others stay slack); Multigait: its gait; else zero."""
    action = np.zeros(shape, dtype=np.float32)
    bend = min(1.0, 0.2 + 0.02 * k)
    if robot == "Trunk" and shape == (5,):
        action[:] = (0.0, bend, 0.0, bend, 1.0)
    elif robot == "Trunk" and shape == (9,):
        action[:] = -1.0
        action[[1, 5]] = -1.0 + bend
        action[8] = 1.0
    elif robot == "Multigait" and shape == (3,):
        gait = registry.load_task("multigait").gait
        action[:] = gait[k % len(gait)]
    return action


def speed(env_id: str, backend: str, dt: float, steps: int, repeats: int, **env_kwargs) -> float:
    """Best-of-``repeats`` real-time factor over ``steps`` env steps of the workload.

    Raises:
        ValueError: the backend refuses ``dt`` (naming its limit).
    """
    env = gym.make(env_id, backend=backend, dt=dt, **env_kwargs).unwrapped
    try:
        robot, best = env.task.robot, 0.0
        for _ in range(repeats):
            env.reset(seed=0)
            actions = [speed_action(robot, env.action_space.shape, k) for k in range(steps)]
            start = time.perf_counter()
            for action in actions:
                env.step(action)
            best = max(best, steps * env.task.control_dt / (time.perf_counter() - start))
    finally:
        env.close()
    return best


def _speed_table(config: MeasureConfig) -> list[dict[str, Any]]:
    budget, name = config.budget, task_name(config.robot)
    rows = []
    for env_id, (task, fidelity) in registry.env_ids().items():
        if task != name:
            continue
        steps, repeats = (
            (budget.speed_fem_steps, 1)
            if fidelity == "fem"
            else (budget.speed_steps, budget.speed_repeats)
        )
        for backend in registry.backend_names(fidelity, registry.task_design(task)):
            rtf, refused = [], {}
            for dt in SPEED_DTS:
                try:
                    rtf.append(speed(env_id, backend, dt, steps, repeats))
                except ValueError as err:
                    rtf.append(None)
                    refused[str(dt)] = str(err)
            row = {"env_id": env_id, "backend": backend, "steps": steps, "repeats": repeats}
            rows.append(row | {"rtf": rtf, "refused": refused, "paper": PAPER_RTF.get(env_id)})
    return rows


def _calibration_table(config: MeasureConfig) -> list[dict[str, Any]]:
    task = registry.load_task(task_name(config.robot))()
    dt, rows, references = config.budget.dt, [], {}
    for variant in config.variants:
        if variant.backend not in references:
            references[variant.backend] = calibration.record_references(task, variant.backend, dt)
        reference, validation = references[variant.backend]
        env = gym.make(registry.env_id(task_name(config.robot), "proxy"), **variant.env_kwargs())
        params = dict(env.unwrapped.params)
        env.close()
        errors = calibration.proxy_errors
        fit, _ = errors(task, variant.backend, params, reference, dt)
        held, _ = errors(task, variant.backend, params, validation, dt, held_out=True)
        rows.append(
            {
                "variant": variant.name,
                "backend": variant.backend,
                "optimization_error": float(fit.mean()),
                "validation_error": float(held.mean()),
                "characteristic_length": task.characteristic_length,
            }
        )
    return rows


def _peers_tables(config: MeasureConfig) -> dict[str, Any]:
    from softproxy_bench.bench import peers  # MuJoCo flex, both proxies and the FEM core

    budget = config.budget

    def given(value: tuple | None, default: tuple) -> tuple:
        return default if value is None else value

    return {
        "cantilever": peers.cantilever(given(budget.peers_grids, peers.GRIDS)),
        "arc": peers.arcs(
            given(budget.peers_segments, peers.PROXY_SEGMENTS),
            given(budget.peers_rod_elements, peers.ROD_ELEMENTS),
        ),
    }


def measure(config: MeasureConfig) -> dict[str, Any]:
    """The measurement's metrics: ``{"speed": rows}``, ``{"calibration": rows}`` or
    ``{"peers": {"cantilever": ..., "arc": ...}}``."""
    table = {"speed": _speed_table, "calibration": _calibration_table, "peers": _peers_tables}
    return {config.kind: table[config.kind](config)}
