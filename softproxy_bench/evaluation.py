"""Evaluate a policy on seeded episodes; policy cards (what a policy file was trained for).

A *policy* is a callable ``obs -> action`` (float32 arrays of the env's spaces). It may
have ``reset(seed)``, called at the start of every episode with that episode's seed (a
stateful heuristic clears its phase, a random policy reseeds).

An *agent* is a plugin of entry-point group ``softproxy_bench.agents``, found with
:func:`softproxy_bench.registry.load_agent`; the core never imports one by name. It has

- ``trainable`` (bool);
- ``policy(env, seed=0, path=None) -> Policy`` — a scripted agent ignores ``path``; a
  learner loads the policy file at ``path`` (checking its card) or, with None, the one it
  ships for the env's ID;
- learners also ``train(env_id, *, out, timesteps, seed, n_envs, backend, env_kwargs,
  progress) -> Path`` (the policy file written) and ``shipped() -> dict[str, Path]``.

A *policy file* ``NAME.npz`` has its card ``NAME.json`` beside it (:class:`PolicyCard`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "CARD_FORMAT",
    "EvaluationResult",
    "IncompatiblePolicy",
    "Policy",
    "PolicyCard",
    "card_path",
    "design_hash",
    "evaluate",
    "file_sha256",
    "make_env",
    "markdown_table",
]

Policy = Callable[[np.ndarray], np.ndarray]
CARD_FORMAT = 1


class IncompatiblePolicy(ValueError):
    """A policy file whose card does not match the environment it is asked to drive."""


def make_env(
    env_id: str, backend: str | None = None, env_kwargs: dict[str, Any] | None = None
) -> gym.Env:
    """``gymnasium.make`` of a registered ID, with an optional backend and task keywords.

    Module level (and importing the package) so that subprocess workers can build it.
    """
    import softproxy_bench  # noqa: F401  registers the IDs in a fresh worker process

    kwargs = dict(env_kwargs or {})
    if backend is not None:
        kwargs["backend"] = backend
    return gym.make(env_id, **kwargs)


def _plain(value: Any) -> Any:
    """JSON-able form of a design value: dataclasses and arrays become dicts and lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return np.round(value.astype(float), 12).tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return round(float(value), 12)
    return value


def design_hash(env: gym.Env) -> str:
    """Short SHA-256 of the env's robot design and scene (every parameter, SI units)."""
    task = env.unwrapped.task
    text = json.dumps({"design": _plain(task.design), "scene": _plain(task.scene)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def card_path(policy_path: str | Path) -> Path:
    """The card of a policy file: same name, ``.json``."""
    return Path(policy_path).with_suffix(".json")


@dataclass
class PolicyCard:
    """What a policy file was trained for and how well it did (stored as JSON beside it).

    Attributes:
        agent: the agent entry point that trained it and loads it (``sb3-ppo``).
        env_id, backend, env_kwargs: the training environment.
        observation_shape, action_shape: the env's space shapes; loading refuses a
            policy whose shapes differ from the env's.
        design_hash: :func:`design_hash` of the training env (a mismatch warns: the robot
            or scene parameters changed since).
        timesteps, seed, wall_time_s, steps_per_s: the training run.
        hyperparameters: the agent's settings.
        network: how to rebuild the policy from the file (layers, activation, obs
            normalization).
        evaluation: scores of :func:`evaluate` (success_rate, mean_final_distance, …).
        sha256: hash of the policy file.
    """

    agent: str
    env_id: str
    backend: str
    observation_shape: list[int]
    action_shape: list[int]
    design_hash: str
    timesteps: int
    seed: int
    wall_time_s: float
    steps_per_s: float
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    network: dict[str, Any] = field(default_factory=dict)
    evaluation: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""
    format: int = CARD_FORMAT

    def save(self, policy_path: str | Path) -> Path:
        path = card_path(policy_path)
        path.write_text(json.dumps(dataclasses.asdict(self), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, policy_path: str | Path) -> PolicyCard:
        path = card_path(policy_path)
        if not path.is_file():
            raise IncompatiblePolicy(f"policy {policy_path} has no card {path}")
        data = json.loads(path.read_text())
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def check(self, env: gym.Env, policy_path: str | Path | None = None) -> None:
        """Raise :class:`IncompatiblePolicy` unless the env has the card's spaces (and the
        file its hash); warn if the design changed."""
        obs_shape = list(env.observation_space.shape)
        act_shape = list(env.action_space.shape)
        if obs_shape != list(self.observation_shape) or act_shape != list(self.action_shape):
            raise IncompatiblePolicy(
                f"policy trained on {self.env_id} with observation shape "
                f"{tuple(self.observation_shape)} and action shape {tuple(self.action_shape)}; "
                f"this env has {tuple(obs_shape)} and {tuple(act_shape)}"
            )
        if policy_path is not None and self.sha256 and file_sha256(policy_path) != self.sha256:
            raise IncompatiblePolicy(f"policy file {policy_path} does not match its card's sha256")
        current = design_hash(env)
        if current != self.design_hash:
            import warnings

            warnings.warn(
                f"policy was trained on design {self.design_hash}, this env has {current}",
                RuntimeWarning,
                stacklevel=2,
            )


@dataclass(frozen=True)
class EvaluationResult:
    """Scores of one policy on ``episodes`` seeded episodes (seeds seed … seed+episodes−1).

    Attributes:
        success_rate: fraction of episodes that ended in success.
        mean_return, mean_length: per episode (length in env steps).
        final: mean over episodes of every numeric scalar the task reports in ``info`` at
            the last step (e.g. ``distance`` in m for the Trunk).
        diverged: number of episodes ended by a diverged simulation.
    """

    env_id: str
    policy: str
    episodes: int
    seed: int
    success_rate: float
    mean_return: float
    mean_length: float
    final: dict[str, float]
    diverged: int
    successes: tuple[bool, ...] = ()

    @property
    def mean_final_distance(self) -> float:
        return self.final.get("distance", float("nan"))

    def as_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["successes"] = list(self.successes)
        return data


def evaluate(
    env: gym.Env | str,
    policy: Policy,
    episodes: int = 50,
    seed: int = 0,
    name: str | None = None,
    backend: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> EvaluationResult:
    """Run ``policy`` for ``episodes`` episodes reset with seeds ``seed + i``.

    Deterministic for a fixed seed when the policy is (the env's reset is). ``env`` is an
    env or a registered ID (then built with ``backend`` and ``env_kwargs`` and closed).
    """
    own = isinstance(env, str)
    env_id = env if own else (env.spec.id if env.spec is not None else type(env).__name__)
    if own:
        env = make_env(env, backend, env_kwargs)
    returns, lengths, successes, diverged = [], [], [], 0
    finals: dict[str, list[float]] = {}
    try:
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            if hasattr(policy, "reset"):
                policy.reset(seed + i)
            total, steps = 0.0, 0
            while True:
                obs, reward, terminated, truncated, info = env.step(policy(obs))
                total += float(reward)
                steps += 1
                if terminated or truncated:
                    break
            returns.append(total)
            lengths.append(steps)
            successes.append(bool(info.get("is_success", False)))
            diverged += bool(info.get("diverged", False))
            for key, value in info.items():
                if key in ("is_success", "diverged", "sim_time"):
                    continue
                if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(
                    value, bool
                ):
                    finals.setdefault(key, []).append(float(value))
    finally:
        if own:
            env.close()
    return EvaluationResult(
        env_id=env_id,
        policy=name or getattr(policy, "name", type(policy).__name__),
        episodes=episodes,
        seed=seed,
        success_rate=float(np.mean(successes)) if successes else float("nan"),
        mean_return=float(np.mean(returns)) if returns else float("nan"),
        mean_length=float(np.mean(lengths)) if lengths else float("nan"),
        final={k: float(np.mean(v)) for k, v in sorted(finals.items())},
        diverged=diverged,
        successes=tuple(successes),
    )


def markdown_table(results: Sequence[EvaluationResult]) -> str:
    """A markdown table of results: success, final distance (Trunk) or distance walked
    (Multigait), return, length."""
    walked = any("forward_distance" in r.final for r in results)
    label = "walked (mm)" if walked else "final distance (mm)"
    lines = [
        f"| policy | env | episodes (seeds) | success | {label} | return | length |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        seeds = f"{r.episodes} ({r.seed}–{r.seed + r.episodes - 1})"
        distance = (
            r.final.get("forward_distance", float("nan")) if walked else r.mean_final_distance
        )
        lines.append(
            f"| {r.policy} | {r.env_id} | {seeds} | {100 * r.success_rate:.0f} % | "
            f"{1000 * distance:.2f} | {r.mean_return:.4f} | {r.mean_length:.1f} |"
        )
    return "\n".join(lines)
