"""What both learners share: training curves as CSV, the held-out evaluation and the card."""

from __future__ import annotations

import csv
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from softproxy_bench.evaluation import (
    Policy,
    PolicyCard,
    design_hash,
    evaluate,
    file_sha256,
    make_env,
    markdown_table,
)

__all__ = [
    "EVAL_EPISODES",
    "EVAL_SEED",
    "VALIDATION_SEED",
    "Curve",
    "Demonstrations",
    "StepCounter",
    "Validator",
    "demonstrations",
    "finish",
    "ppo_budget",
    "report_steps",
]

#: Held-out evaluation: seeds far from the training seeds (which seed only the first reset).
EVAL_SEED = 10_000
EVAL_EPISODES = 50
#: Model selection during training: seeds disjoint from the held-out ones (and from the
#: warm start's, 100 000 +).
VALIDATION_SEED = 20_000
CURVE_COLUMNS = (
    "timesteps",
    "wall_s",
    "episodes",
    "mean_return",
    "success_rate",
    "mean_final_distance",
)


@dataclass
class Demonstrations:
    """Teacher rollouts for a warm start: per step obs (N, D), the teacher's action (N, A)
    and the discounted return from that step (N,), plus the rollouts' success rate."""

    obs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    success_rate: float
    steps: int


def demonstrations(
    env_id: str,
    backend: str | None,
    env_kwargs: dict[str, Any] | None,
    episodes: int,
    seed: int,
    gamma: float,
    noise: float = 0.0,
    student: Policy | None = None,
    progress: bool = False,
    desc: str = "teacher episodes",
) -> Demonstrations:
    """Roll out the robot's scripted heuristic (:data:`~.scripted.SCRIPTED`) for behaviour
    cloning; the labels are always the teacher's actions. Every other episode executes them
    plus Gaussian noise of std ``noise`` (DART: the states cover the teacher's recoveries);
    with a ``student`` policy, the student's actions are executed instead (DAgger: the
    states are the student's own). Seeds ``seed + i``; keep them away from
    :data:`EVAL_SEED`. ``progress`` shows a bar over the episodes."""
    from softproxy_bench.agents.scripted import SCRIPTED

    env = make_env(env_id, backend, env_kwargs)
    teacher = SCRIPTED[env.unwrapped.task.robot](env)
    rng = np.random.default_rng(seed)
    all_obs, all_actions, all_returns, successes = [], [], [], []
    try:
        for i in tqdm(range(episodes), desc=desc, disable=not progress, leave=False):
            obs, _ = env.reset(seed=seed + i)
            teacher.reset(seed + i)
            sigma = noise if i % 2 else 0.0
            rewards = []
            while True:
                action = teacher(obs)
                all_obs.append(obs)
                all_actions.append(action)
                if student is not None:
                    action = student(obs)
                action = action + sigma * rng.standard_normal(action.shape)
                obs, reward, terminated, truncated, info = env.step(
                    np.clip(action, -1.0, 1.0).astype(np.float32)
                )
                rewards.append(float(reward))
                if terminated or truncated:
                    break
            ret, returns = 0.0, []
            for r in reversed(rewards):
                ret = r + gamma * ret
                returns.append(ret)
            all_returns.extend(reversed(returns))
            successes.append(bool(info.get("is_success", False)))
    finally:
        env.close()
    return Demonstrations(
        np.asarray(all_obs, np.float32),
        np.asarray(all_actions, np.float32),
        np.asarray(all_returns, np.float32),
        float(np.mean(successes)),
        len(all_obs),
    )


def ppo_budget(
    budget: int, rollout: int, spent: int = 0, validation: int = 0, every: int = 1
) -> int:
    """The env steps left to PPO by a ``budget``: whole rollouts of ``rollout`` steps (all
    envs together) after ``spent`` steps (a warm start), less the validations of
    ``validation`` steps each that PPO triggers (one every ``every`` steps and one at the
    end). 0 when not one rollout fits."""
    ppo = (budget - spent - validation) // rollout * rollout
    while ppo > 0 and spent + ppo + validation * (ppo // every + 1) > budget:
        ppo -= rollout
    return max(ppo, 0)


def report_steps(steps: dict[str, int]) -> None:
    """Print the env steps spent per phase (the held-out evaluation comes after)."""
    parts = ", ".join(f"{phase} {n}" for phase, n in steps.items())
    print(f"env steps  {parts}; total {sum(steps.values())}", flush=True)


class StepCounter(gym.Wrapper):
    """Counts the env steps taken (``steps``), so that a budget can be checked; ticks
    ``bar`` once per finished episode when one is set."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0
        self.bar: Any = None

    def step(self, action: Any) -> Any:
        result = super().step(action)
        self.steps += 1
        if self.bar is not None and (result[2] or result[3]):
            self.bar.update(1)
        return result


class Validator:
    """Keeps the best policy seen during training by its score on ``episodes`` validation
    goals (seeds :data:`VALIDATION_SEED` …): success rate, then mean final distance. The
    held-out goals (:data:`EVAL_SEED`) stay unseen until the final evaluation. ``steps``
    counts the env steps spent validating; ``progress`` shows a bar per validation."""

    def __init__(
        self,
        env_id: str,
        backend: str | None,
        env_kwargs: dict[str, Any] | None,
        episodes: int,
        progress: bool = False,
    ) -> None:
        self.env = StepCounter(make_env(env_id, backend, env_kwargs))
        self.episodes = episodes
        self.progress = progress
        self.best: Any = None
        self.best_score = (-np.inf, -np.inf)
        self.best_timesteps = -1
        self.history: list[tuple[int, float, float]] = []

    def __call__(self, policy: Policy, timesteps: int) -> tuple[float, float]:
        with tqdm(
            total=self.episodes, desc="validation", disable=not self.progress, leave=False
        ) as bar:
            self.env.bar = bar
            result = evaluate(self.env, policy, self.episodes, VALIDATION_SEED)
            self.env.bar = None
        score = (result.success_rate, -result.mean_final_distance)
        self.history.append((int(timesteps), *score))
        if score > self.best_score:
            self.best, self.best_score, self.best_timesteps = policy, score, int(timesteps)
        print(
            f"validation at {timesteps} steps: {100 * score[0]:.0f} % success, "
            f"{-1000 * score[1]:.1f} mm (best {100 * self.best_score[0]:.0f} % "
            f"at {self.best_timesteps})",
            flush=True,
        )
        return score

    @property
    def steps(self) -> int:
        return self.env.steps

    def close(self) -> None:
        self.env.close()


class Curve:
    """Training curve: finished episodes in, a CSV row of running means per ``log()``.

    Columns: timesteps, wall_s, episodes (so far), mean_return / success_rate /
    mean_final_distance (m) over the last ``window`` episodes.
    """

    def __init__(self, path: Path, window: int = 100) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.file = path.open("w", newline="")
        self.writer = csv.writer(self.file)
        self.writer.writerow(CURVE_COLUMNS)
        self.returns: deque[float] = deque(maxlen=window)
        self.successes: deque[float] = deque(maxlen=window)
        self.distances: deque[float] = deque(maxlen=window)
        self.episodes = 0
        self.start = time.perf_counter()

    def episode(self, ret: float, success: bool, distance: float | None) -> None:
        self.episodes += 1
        self.returns.append(float(ret))
        self.successes.append(float(success))
        if distance is not None and np.isfinite(distance):
            self.distances.append(float(distance))

    def means(self) -> dict[str, float]:
        def mean(values: deque[float]) -> float:
            return float(np.mean(values)) if values else float("nan")

        return {
            "mean_return": mean(self.returns),
            "success_rate": mean(self.successes),
            "mean_final_distance": mean(self.distances),
        }

    def log(self, timesteps: int) -> dict[str, float]:
        means = self.means()
        wall = time.perf_counter() - self.start
        self.writer.writerow([timesteps, f"{wall:.2f}", self.episodes, *means.values()])
        self.file.flush()
        return means

    def close(self) -> None:
        self.file.close()


def finish(
    policy: Any,
    policy_path: Path,
    *,
    agent: str,
    env_id: str,
    backend: str | None,
    env_kwargs: dict[str, Any] | None,
    timesteps: int,
    seed: int,
    wall_time_s: float,
    hyperparameters: dict[str, Any],
    eval_episodes: int = EVAL_EPISODES,
) -> PolicyCard:
    """Evaluate the exported policy on held-out seeds and write its card."""
    env = make_env(env_id, backend, env_kwargs)
    try:
        result = evaluate(env, policy, eval_episodes, EVAL_SEED, name=agent)
        print(markdown_table([result]))
        card = PolicyCard(
            agent=agent,
            env_id=env_id,
            backend=env.unwrapped.backend_name,
            observation_shape=list(env.observation_space.shape),
            action_shape=list(env.action_space.shape),
            design_hash=design_hash(env),
            timesteps=int(timesteps),
            seed=int(seed),
            wall_time_s=round(wall_time_s, 2),
            steps_per_s=round(timesteps / max(wall_time_s, 1e-9), 1),
            env_kwargs=dict(env_kwargs or {}),
            hyperparameters=hyperparameters,
            network=policy.network(),
            evaluation={
                "episodes": result.episodes,
                "seed": result.seed,
                "success_rate": result.success_rate,
                "mean_final_distance": result.mean_final_distance,
                "mean_return": result.mean_return,
            },
            sha256=file_sha256(policy_path),
        )
        card.save(policy_path)
    finally:
        env.close()
    return card
