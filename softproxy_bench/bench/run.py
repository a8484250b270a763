"""One benchmark run through its stages, into its record.

1. train (a learner with a budget only): the agent's own ``train`` on the run's proxy
   variant (on the FEM, for a direct-FEM learner), its policy file under
   ``{out}/work/{run_id}/``;
2. evaluate on the proxy: :func:`softproxy_bench.evaluation.evaluate` on the variant,
   ``eval_episodes`` goals from ``eval_seed``;
3. transfer to the FEM: on each of the first ``transfer_episodes`` goals, the policy's own
   episode on the proxy and its closed-loop transfer (``{Robot}-Transfer-v0`` with the
   variant as the proxy), both ``transfer_steps`` env steps long, per-step series kept; a
   policy learned on the FEM itself plays there directly instead;
4. evaluate on the FEM: the transfer episodes scored, FEM against the proxy's own episode
   on the same goal and horizon (the gap, as a fraction of the robot's length).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import evaluation, registry
from softproxy_bench.bench import store
from softproxy_bench.bench.episodes import (
    load_policy,
    run_episode,
    summary,
    task_name,
    transfer_id,
)
from softproxy_bench.bench.suite import MeasureConfig, RunConfig, Unit

__all__ = ["PROGRESS_STAGES", "Progress", "execute"]

#: The stages that report progress, and their unit: runs trained, episodes played.
PROGRESS_STAGES = {"train": "run", "proxy": "episode", "transfer": "episode"}

Progress = Callable[[str, int], None]


def _quiet(stage: str, n: int) -> None:
    """A :data:`Progress` that reports nowhere."""


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _fem_direct(config: RunConfig) -> tuple[str, dict[str, Any]]:
    """The FEM env a direct-FEM learner trains and plays on: its ID and keywords (the
    proxy's action layout, the budget's time step and FEM options)."""
    budget = config.budget
    kwargs: dict[str, Any] = {"command": "configuration", "dt": budget.dt}
    if budget.fem_options:
        kwargs["backend_options"] = dict(budget.fem_options)
    return registry.env_id(task_name(config.robot), "fem"), kwargs


def _train(config: RunConfig, proxy_id: str, out: Path) -> str:
    """Train the run's learner on its proxy variant, or on the FEM for a direct-FEM
    learner (whose held-out scoring is the transfer stage's episodes, FEM steps being
    dear); the policy file's path."""
    variant, budget = config.variant, config.budget
    if config.agent.trained_on == "fem":
        (env_id, kwargs), backend = _fem_direct(config), None
        held_out = budget.transfer_episodes
    else:
        params = {k: v for k, v in variant.env_kwargs().items() if k != "backend"}
        env_id, kwargs, backend = proxy_id, params | {"dt": budget.dt}, variant.backend
        held_out = budget.eval_episodes
    path = registry.load_agent(config.agent.name).train(
        env_id,
        out=out / "work" / config.run_id,
        timesteps=config.agent.timesteps,
        seed=config.seed,
        n_envs=budget.n_envs,
        backend=backend,
        env_kwargs=kwargs,
        progress=False,
        eval_episodes=held_out,
    )
    return str(path)


def _proxy_scores(result: evaluation.EvaluationResult) -> dict[str, Any]:
    key = result.outcome_key
    return {
        "episodes": result.episodes,
        "success_rate": result.success_rate,
        "outcome_mean": result.final.get(key, float("nan")),
        "outcome_median": result.final_median.get(key, float("nan")),
        "diverged": result.diverged,
        "mean_return": result.mean_return,
    }


def _fem_scores(episodes: list[dict[str, Any]], length: float) -> dict[str, Any]:
    """The FEM evaluation: the transfer episodes' scores and their gaps to the proxy's."""
    fem = [e["fem"] for e in episodes]
    own = [e["proxy"] for e in episodes]
    pairs = list(zip(fem, own, strict=True))
    statuses: dict[str, int] = {}
    for f in fem:
        for status, n in f["qp_statuses"].items():
            statuses[status] = statuses.get(status, 0) + n
    return {
        "episodes": len(fem),
        "success_rate": _mean([f["success"] for f in fem]),
        "outcome_mean": _mean([f["outcome"] for f in fem]),
        "outcome_median": float(np.median([f["outcome"] for f in fem])),
        "mean_return": _mean([f["return"] for f in fem]),
        "diverged": sum(f["diverged"] for f in fem),
        "tracking_error": _mean([f["tracking_error"] for f in fem]),
        "qp_statuses": statuses,
        "proxy_success_rate": _mean([o["success"] for o in own]),
        "proxy_outcome_mean": _mean([o["outcome"] for o in own]),
        "proxy_mean_return": _mean([o["return"] for o in own]),
        "gap": _mean([abs(f["outcome"] - o["outcome"]) / length for f, o in pairs]),
        "wall_s": sum(f["wall_s"] for f in fem),
        "sim_time_s": sum(f["sim_time_s"] for f in fem),
    }


def _evaluate_proxy(
    config: RunConfig, proxy_id: str, kwargs: dict[str, Any], policy_file: str | None
) -> tuple[Any, list[str], evaluation.EvaluationResult]:
    """The policy (loaded on the variant), its loading's warnings and its proxy scores."""
    budget = config.budget
    env = gym.make(proxy_id, **kwargs)
    try:
        policy, notes = load_policy(config.agent.name, env, config.seed, policy_file)
        result = evaluation.evaluate(
            env, policy, budget.eval_episodes, budget.eval_seed, name=config.agent.label
        )
    finally:
        env.close()
    return policy, notes, result


def _transfer(
    config: RunConfig, task: Any, policy: Any, kwargs: dict[str, Any], progress: Progress
) -> list[dict[str, Any]]:
    """Per transfer goal: its seed and the :func:`summary` of the proxy's own episode and
    of the closed-loop transfer (of the policy's own episode on the FEM, for a direct-FEM
    learner)."""
    name, budget = task_name(config.robot), config.budget
    horizon = {} if budget.transfer_steps is None else {"max_episode_steps": budget.transfer_steps}
    if config.agent.trained_on == "fem":
        fem = ("fem", *_fem_direct(config))
    else:
        fem = ("fem", transfer_id(name), kwargs | {"fem_options": dict(budget.fem_options)})
    models = (("proxy", registry.env_id(name, "proxy"), kwargs), fem)
    episodes = []
    for seed in range(budget.eval_seed, budget.eval_seed + budget.transfer_episodes):
        played: dict[str, Any] = {"seed": seed}
        for role, env_id, env_kwargs in models:
            env = gym.make(env_id, **env_kwargs, **horizon)
            try:
                played[role] = summary(run_episode(env, policy, seed), task)
            finally:
                env.close()
        episodes.append(played)
        progress("transfer", 1)
    return episodes


def _provenance(config: Unit) -> dict[str, Any]:
    """What every record states about how it was made."""
    return {
        "format": store.RECORD_FORMAT,
        "run_id": config.run_id,
        "config": config.as_dict(),
        "versions": store.package_versions(),
        "commit": store.git_commit(),
        "machine": store.machine(),
    }


def _measurement(config: MeasureConfig) -> dict[str, Any]:
    from softproxy_bench.bench import measure

    begin = time.perf_counter()
    metrics = measure.measure(config)
    wall = time.perf_counter() - begin
    return _provenance(config) | {
        "seeds": {},
        "wall_time_s": wall,
        "stage_wall_s": {config.kind: wall},
        "metrics": metrics,
        "series": [],
    }


def execute(config: Unit, out: Path, progress: Progress = _quiet) -> dict[str, Any]:
    """Run ``config``'s stages (module docstring), or take its measurement
    (:mod:`~softproxy_bench.bench.measure`); return its record, unwritten. ``out`` holds a
    learner's training files; ``progress(stage, n)`` hears of ``n`` units done."""
    if isinstance(config, MeasureConfig):
        return _measurement(config)
    begin = time.perf_counter()
    name = task_name(config.robot)
    task = registry.load_task(name)
    proxy_id, budget = registry.env_id(name, "proxy"), config.budget
    kwargs = config.variant.env_kwargs() | {"dt": budget.dt}
    walls: dict[str, float] = {}

    policy_file = None
    if config.agent.timesteps is not None:
        start = time.perf_counter()
        policy_file = _train(config, proxy_id, Path(out))
        walls["train"] = time.perf_counter() - start
        progress("train", 1)

    start = time.perf_counter()
    policy, notes, result = _evaluate_proxy(config, proxy_id, kwargs, policy_file)
    walls["proxy"] = time.perf_counter() - start
    progress("proxy", budget.eval_episodes)

    start = time.perf_counter()
    episodes = _transfer(config, task, policy, kwargs, progress)
    walls["transfer"] = time.perf_counter() - start

    series = [
        {"seed": e["seed"], "proxy": e["proxy"].pop("series"), "fem": e["fem"].pop("series")}
        for e in episodes
    ]
    return _provenance(config) | {
        "seeds": {
            "run": config.seed,
            "noise": config.variant.noise_seed,
            "proxy_episodes": [budget.eval_seed + i for i in range(budget.eval_episodes)],
            "transfer_episodes": [e["seed"] for e in episodes],
        },
        "wall_time_s": time.perf_counter() - begin,
        "stage_wall_s": walls,
        "metrics": {
            "outcome_key": task.outcome_key,
            "has_success": task.has_success,
            "characteristic_length": task.characteristic_length,
            "proxy": _proxy_scores(result),
            "fem": _fem_scores(episodes, task.characteristic_length),
            "transfer_episodes": episodes,
        },
        "series": series,
        "policy_file": policy_file,
        "warnings": notes,
    }
