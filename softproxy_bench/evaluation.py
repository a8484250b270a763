"""Evaluate a policy on seeded episodes; policy cards (what a policy file was trained for);
the contract of agents.

A *policy* is a callable ``obs -> action`` (float32 arrays of the env's spaces). It may
have ``reset(seed)``, called at the start of every episode with that episode's seed (a
stateful heuristic clears its phase, a random policy reseeds).

An *agent* is a plugin of entry-point group ``softproxy_bench.agents``, found with
:func:`softproxy_bench.registry.load_agent`; the core never imports one by name. What it
has is :class:`Agent` (``trainable``, ``policy``); a learner is also a :class:`Learner`
(``train``, ``shipped``).

A *policy file* ``NAME.npz`` has its card ``NAME.json`` beside it (:class:`PolicyCard`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from softproxy_bench.task import check_integer

__all__ = [
    "CARD_FORMAT",
    "Agent",
    "EvaluationResult",
    "IncompatiblePolicy",
    "Learner",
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


@runtime_checkable
class Agent(Protocol):
    """An agent: what :func:`~softproxy_bench.registry.load_agent` returns for a plugin of
    entry-point group ``softproxy_bench.agents`` (the project's are classes whose members
    are class or static methods, used without an instance).

    An agent may also have ``proxy_layout`` (bool; False where absent): its policies act in
    the proxy's action layout, so a FEM env for them is made with
    ``command="configuration"``.
    """

    @property
    def trainable(self) -> bool:
        """Whether the agent learns; one that does is also a :class:`Learner`."""
        ...

    def policy(self, env: gym.Env, seed: int = 0, path: str | Path | None = None) -> Policy:
        """The policy that drives ``env``. A scripted agent ignores ``path``; a learner
        loads the policy file at ``path`` (checking its card against the env) or, with
        None, the one it ships for the env's ID (KeyError if it ships none). ``seed``
        seeds a random policy."""
        ...


@runtime_checkable
class Learner(Agent, Protocol):
    """An agent that trains policies and ships some (``trainable`` is True)."""

    def train(
        self,
        env_id: str,
        *,
        out: str | Path,
        timesteps: int | None = None,
        seed: int = 0,
        n_envs: int | None = None,
        backend: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        progress: bool = True,
        eval_episodes: int = 50,
        **overrides: Any,
    ) -> Path:
        """Train on the registered ID ``env_id`` and return the policy file written under
        ``out`` (its card beside it).

        Args:
            timesteps: the env steps all of training may take; None: the agent's recipe.
            seed: the training seed.
            n_envs: parallel envs; None: the recipe's.
            backend, env_kwargs: the training env, as :func:`make_env` takes them.
            progress: show progress bars.
            eval_episodes: held-out episodes of the evaluation written on the card.
            **overrides: hyperparameters replacing the recipe's.
        """
        ...

    def shipped(self) -> dict[str, Path]:
        """Env ID → the policy file this agent ships for it (loaded when no path is given)."""
        ...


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
        env_id, backend: the environment and its backend's name.
        success_rate: fraction of episodes that ended in success; a diverged episode is a
            failure. 0 for a task without a success state (its ``has_success`` False).
        mean_return, mean_length: per episode (length in env steps).
        final, final_median: mean and median over episodes of every numeric scalar the
            task reports in ``info`` at the last valid step (e.g. ``distance`` in m for the
            Trunk); a diverged episode's are those of the step before it diverged.
        diverged: number of episodes ended by a diverged simulation.
        outcome_key: the task's ``outcome_key``, the ``final`` entry (m) it is judged by.
        has_success: whether the task has a success state (the Multigait only walks).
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
    backend: str = ""
    outcome_key: str = ""
    has_success: bool = True
    final_median: dict[str, float] = field(default_factory=dict)

    @property
    def mean_final_distance(self) -> float:
        """Mean final cube–goal distance, m (NaN for a task without ``distance``)."""
        return self.final.get("distance", float("nan"))

    @property
    def median_final_distance(self) -> float:
        """Median final cube–goal distance, m (NaN for a task without ``distance``)."""
        return self.final_median.get("distance", float("nan"))

    def as_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["successes"] = list(self.successes)
        return data


# The env's own entries of ``info``; the others are the task's figures.
_ENV_KEYS = frozenset({"sim_time", "is_success", "diverged", "diverged_reason"})


def _figures(info: dict[str, Any]) -> dict[str, float]:
    """The task's numeric scalars in a step's ``info``."""
    return {
        key: float(value)
        for key, value in info.items()
        if key not in _ENV_KEYS
        and isinstance(value, (int, float, np.floating, np.integer))
        and not isinstance(value, (bool, np.bool_))
    }


def _episode(env: gym.Env, policy: Policy, seed: int) -> tuple[float, int, bool, bool, dict]:
    """One episode: return, length, success, diverged and the last valid step's figures."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    figures = _figures(info)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += float(reward)
        steps += 1
        diverged = bool(info.get("diverged", False))
        # A diverged step's info has no task keys: the episode ends where it last was
        # valid, so that a policy that flings the cube is scored on it, not left out.
        if not diverged:
            figures = _figures(info)
        if terminated or truncated:
            break
    success = bool(info.get("is_success", False)) and not diverged
    return total, steps, success, diverged, figures


def _statistic(values: list[float], reduce: Callable[[list[float]], Any]) -> float:
    return float(reduce(values)) if values else float("nan")


def evaluate(
    env: gym.Env | str,
    policy: Policy,
    episodes: int = 50,
    seed: int = 0,
    name: str | None = None,
    backend: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> EvaluationResult:
    """Run ``policy`` for ``episodes`` (≥ 1) episodes reset with seeds ``seed + i``.

    Deterministic for a fixed seed when the policy is (the env's reset is). ``env`` is an
    env or a registered ID (then built with ``backend`` and ``env_kwargs`` and closed).
    Raises ValueError for fewer than one episode (TypeError for a non-integer).
    """
    episodes = check_integer("episodes", episodes, 1)
    own = isinstance(env, str)
    env_id = env if own else (env.spec.id if env.spec is not None else type(env).__name__)
    if own:
        env = make_env(env, backend, env_kwargs)
    task = getattr(env.unwrapped, "task", None)
    returns, lengths, successes, diverged = [], [], [], 0
    finals: dict[str, list[float]] = {}
    try:
        for i in range(episodes):
            total, steps, success, crashed, figures = _episode(env, policy, seed + i)
            returns.append(total)
            lengths.append(steps)
            successes.append(success)
            diverged += crashed
            for key, value in figures.items():
                finals.setdefault(key, []).append(value)
    finally:
        if own:
            env.close()
    return EvaluationResult(
        env_id=env_id,
        policy=name or getattr(policy, "name", type(policy).__name__),
        episodes=episodes,
        seed=seed,
        success_rate=_statistic(successes, np.mean),
        mean_return=_statistic(returns, np.mean),
        mean_length=_statistic(lengths, np.mean),
        final={k: _statistic(v, np.mean) for k, v in sorted(finals.items())},
        diverged=diverged,
        successes=tuple(successes),
        backend=getattr(env.unwrapped, "backend_name", ""),
        outcome_key=getattr(task, "outcome_key", ""),
        has_success=getattr(task, "has_success", True),
        final_median={k: _statistic(v, np.median) for k, v in sorted(finals.items())},
    )


def _mm(value: float) -> str:
    return f"{1000 * value:.2f}"


def markdown_table(results: Sequence[EvaluationResult]) -> str:
    """A markdown table of results: policy, env, backend, seeds, success (for a task that
    has a success state), mean and median final outcome (``outcome_key``, mm), diverged
    episodes, return, length. A cell that does not apply to a row's task is "–"."""
    show_success = any(r.has_success for r in results)
    keys = list(dict.fromkeys(r.outcome_key for r in results if r.outcome_key))
    header = ["policy", "env", "backend", "episodes (seeds)"]
    header += ["success"] if show_success else []
    for key in keys:
        header += [f"{key} mean (mm)", f"{key} median (mm)"]
    header += ["diverged", "return", "length"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results:
        cells = [r.policy, r.env_id, r.backend or "–"]
        cells.append(f"{r.episodes} ({r.seed}–{r.seed + r.episodes - 1})")
        if show_success:
            cells.append(f"{100 * r.success_rate:.0f} %" if r.has_success else "–")
        for key in keys:
            own = key == r.outcome_key
            figures = (r.final.get(key, float("nan")), r.final_median.get(key, float("nan")))
            cells += [_mm(v) for v in figures] if own else ["–", "–"]
        cells += [str(r.diverged), f"{r.mean_return:.4f}", f"{r.mean_length:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
