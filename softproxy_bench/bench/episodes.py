"""Episodes of the benchmark: which task a robot is, which policy acts, and one timed
episode with the per-step figures that plots need.

Shared by the runner and the demo: a proxy episode and a transfer episode are both
:func:`run_episode` on their env, summarized by :func:`summary`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import registry

__all__ = [
    "Episode",
    "load_policy",
    "run_episode",
    "shipped_agent",
    "summary",
    "task_name",
    "transfer_id",
]


def task_name(robot: str) -> str:
    """The task (entry-point name) of a robot (``Trunk`` → ``trunk``); KeyError naming the
    installed robots for another."""
    by_robot = {plugin.loaded.robot: name for name, plugin in registry.tasks().items()}
    if robot not in by_robot:
        raise KeyError(f"unknown robot {robot!r}; use one of {sorted(by_robot)}")
    return by_robot[robot]


def transfer_id(task: str) -> str:
    """The transfer ID of a task (``trunk`` → ``Trunk-Transfer-v0``); KeyError if none."""
    found = [id_ for id_, name in registry.transfer_ids().items() if name == task]
    if not found:
        raise KeyError(f"the {task} task has no transfer ID (softproxy list)")
    return found[0]


def shipped_agent(env_id: str) -> str:
    """The installed agent that ships a policy for ``env_id``; KeyError if none does."""
    for name, plugin in sorted(registry.agents().items()):
        shipped = getattr(plugin.loaded, "shipped", None)
        if shipped is not None and env_id in shipped():
            return name
    raise KeyError(f"no installed agent ships a policy for {env_id}")


def load_policy(
    agent: str, env: gym.Env, seed: int, path: str | Path | None = None
) -> tuple[Any, list[str]]:
    """The policy of ``agent`` for ``env`` (a learner's ``path`` or, with None, its shipped
    one) and the warnings loading it raised, such as a policy card's design mismatch: a
    variant's parameters are part of the design that the card hashes."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy = registry.load_agent(agent).policy(env, seed=seed, path=path)
    return policy, sorted({str(w.message) for w in caught})


@dataclass
class Episode:
    """One episode: the infos of its reset and of every step, its rewards, and its wall
    time (s)."""

    infos: list[dict[str, Any]] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    wall_s: float = 0.0


def run_episode(
    env: gym.Env,
    policy: Any,
    seed: int,
    on_step: Callable[[gym.Env, dict[str, Any]], None] | None = None,
) -> Episode:
    """Run ``policy`` on ``env`` from ``reset(seed=seed)`` to its end. ``on_step(env,
    info)`` sees the reset and every step (a recorder, say); the wall time spans the reset
    and the steps, the recorder's work included."""
    episode = Episode()
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    episode.infos.append(info)
    if on_step is not None:
        on_step(env, info)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        episode.infos.append(info)
        episode.rewards.append(float(reward))
        if on_step is not None:
            on_step(env, info)
        done = terminated or truncated
    episode.wall_s = time.perf_counter() - start
    return episode


def _numbers(infos: list[dict[str, Any]], key: str) -> list[float]:
    return [float(info[key]) for info in infos if key in info]


def summary(episode: Episode, task: Any) -> dict[str, Any]:
    """An episode's figures: success, the ``outcome`` (the task's ``outcome_key`` at the
    last valid step, m), the return (the sum of its rewards), whether it diverged, env
    steps, sim time (s), wall time (s), the real-time factor, the transfer's mean
    ``tracking_error`` (m) and env steps by worst QP status, and its ``series`` per step
    from the reset: ``sim_time`` (s) and the outcome (m), plus the transfer's
    ``proxy_{outcome}`` and ``tracking_error`` (m) where the env reports them. A diverged
    step has no task keys: the series end before it."""
    key = task.outcome_key
    valid = [info for info in episode.infos if not info.get("diverged", False)]
    last = episode.infos[-1]
    steps = len(episode.infos) - 1
    sim_time = steps * task.control_dt
    series = {"sim_time": _numbers(valid, "sim_time"), key: _numbers(valid, key)}
    for extra in (f"proxy_{key}", "tracking_error"):
        if any(extra in info for info in valid):
            series[extra] = _numbers(valid, extra)
    stepped = [info for info in valid if info is not episode.infos[0]]
    tracking = _numbers(stepped, "tracking_error")
    statuses: dict[str, int] = {}
    for info in stepped:
        if "qp_status" in info:
            statuses[info["qp_status"]] = statuses.get(info["qp_status"], 0) + 1
    return {
        "success": bool(last.get("is_success", False)) and not last.get("diverged", False),
        "outcome": float(valid[-1].get(key, np.nan)),
        "return": float(sum(episode.rewards)),
        "diverged": bool(last.get("diverged", False)),
        "diverged_reason": last.get("diverged_reason"),
        "steps": steps,
        "sim_time_s": sim_time,
        "wall_s": episode.wall_s,
        "rtf": sim_time / episode.wall_s if episode.wall_s > 0 else float("nan"),
        "tracking_error": float(np.mean(tracking)) if tracking else float("nan"),
        "qp_statuses": statuses,
        "series": series,
    }
