"""Plugin discovery through entry points, and Gymnasium registration of the IDs.

Backends live in entry-point group ``softproxy_bench.backends``, tasks in
``softproxy_bench.tasks`` and agents (learners, baselines) in ``softproxy_bench.agents``;
the project's own plugins are found exactly like a third party's. Every task gets the IDs
``{robot}-Proxy-v0`` and ``{robot}-FEM-v0`` for each fidelity
that has at least one installed backend. An ID fixes its task and fidelity: ``gym.make``
refuses ``task=`` and ``fidelity=`` (:func:`check_id_keywords`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any

import gymnasium as gym

from softproxy_bench.design import RobotDesign
from softproxy_bench.simulation import Backend, Fidelity
from softproxy_bench.task import Task

__all__ = [
    "DEFAULT_BACKENDS",
    "AgentNotFound",
    "BackendNotFound",
    "Plugin",
    "agents",
    "backends",
    "check_id_keywords",
    "env_ids",
    "load_agent",
    "load_backend",
    "load_task",
    "make_transfer_env",
    "refresh",
    "register_envs",
    "tasks",
    "transfer_ids",
]

BACKEND_GROUP = "softproxy_bench.backends"
TASK_GROUP = "softproxy_bench.tasks"
AGENT_GROUP = "softproxy_bench.agents"
DEFAULT_BACKENDS: dict[Fidelity, str] = {"proxy": "mujoco", "fem": "fem"}
_FIDELITY_LABEL: dict[Fidelity, str] = {"proxy": "Proxy", "fem": "FEM"}


class BackendNotFound(ValueError):
    """An unknown backend name, or one of the wrong fidelity, was asked for."""


class AgentNotFound(KeyError):
    """An unknown agent name was asked for."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0])


@dataclass(frozen=True)
class Plugin:
    """One discovered entry point: its name, target and the distribution providing it."""

    name: str
    value: str
    distribution: str
    loaded: Any

    @property
    def fidelity(self) -> Fidelity | None:
        return getattr(self.loaded, "fidelity", None)


def _discover(group: str) -> dict[str, Plugin]:
    """Load every entry point of a group; one that fails to import is left out, loudly."""
    found = {}
    for ep in entry_points(group=group):
        dist = ep.dist.name if ep.dist is not None else "?"
        try:
            loaded = ep.load()
        except Exception as err:  # a broken third-party plugin must not break the others
            warnings.warn(
                f"{group} plugin {ep.name!r} ({ep.value}, from {dist}) failed to load: {err!r}",
                RuntimeWarning,
                stacklevel=2,
            )
            continue
        found[ep.name] = Plugin(ep.name, ep.value, dist, loaded)
    return found


@cache
def backends() -> dict[str, Plugin]:
    """Installed backends by name."""
    return _discover(BACKEND_GROUP)


@cache
def tasks() -> dict[str, Plugin]:
    """Installed tasks by name."""
    return _discover(TASK_GROUP)


@cache
def agents() -> dict[str, Plugin]:
    """Installed agents (learners and scripted baselines) by name."""
    return _discover(AGENT_GROUP)


def refresh() -> None:
    """Forget discovered plugins (after installing one at run time) and register anew."""
    backends.cache_clear()
    tasks.cache_clear()
    task_design.cache_clear()
    agents.cache_clear()
    register_envs()


def supports(backend: Any, design: RobotDesign) -> bool:
    """Whether a backend can build ``design``: its optional ``supports(design)``, else yes."""
    check = getattr(backend, "supports", None)
    return True if check is None else bool(check(design))


def backend_names(fidelity: Fidelity, design: RobotDesign | None = None) -> list[str]:
    """Names of the installed backends of one fidelity (that can build ``design``)."""
    return sorted(
        name
        for name, p in backends().items()
        if p.fidelity == fidelity and (design is None or supports(p.loaded, design))
    )


@cache
def task_design(task_name: str) -> RobotDesign:
    """The design of a task built with its default keywords."""
    return load_task(task_name)().design


def load_backend(name: str | None, fidelity: Fidelity) -> Backend:
    """The backend class called ``name`` (None: the fidelity's default).

    Raises:
        BackendNotFound: listing the installed backends of that fidelity.
    """
    name = DEFAULT_BACKENDS[fidelity] if name is None else name
    plugin = backends().get(name)
    if plugin is None or plugin.fidelity != fidelity:
        raise BackendNotFound(
            f"unknown {fidelity} backend {name!r}; installed {fidelity} backends: "
            f"{backend_names(fidelity)}"
        )
    return plugin.loaded


def load_task(name: str) -> type[Task]:
    """The task class called ``name``; raises KeyError listing the installed tasks."""
    plugin = tasks().get(name)
    if plugin is None:
        raise KeyError(f"unknown task {name!r}; installed tasks: {sorted(tasks())}")
    return plugin.loaded


def load_agent(name: str) -> Any:
    """The agent called ``name`` (e.g. ``sb3-ppo``, ``scripted``).

    Raises:
        AgentNotFound: listing the installed agents.
    """
    plugin = agents().get(name)
    if plugin is None:
        raise AgentNotFound(f"unknown agent {name!r}; installed agents: {sorted(agents())}")
    return plugin.loaded


def env_id(task_name: str, fidelity: Fidelity) -> str:
    """Gymnasium ID of a task on a fidelity, e.g. ``Trunk-Proxy-v0``."""
    return f"{load_task(task_name).robot}-{_FIDELITY_LABEL[fidelity]}-v0"


def env_ids() -> dict[str, tuple[str, Fidelity]]:
    """Every ID that has an installed backend, mapped to (task name, fidelity)."""
    ids = {}
    for task_name in sorted(tasks()):
        for fidelity in ("proxy", "fem"):
            if backend_names(fidelity, task_design(task_name)):
                ids[env_id(task_name, fidelity)] = (task_name, fidelity)
    return ids


def transfer_ids() -> dict[str, str]:
    """Every transfer ID, ``{Robot}-Transfer-v0``, mapped to its task name: the tasks whose
    default FEM backend has an inverse model for the design (``supports_inverse``)."""
    ids = {}
    for task_name in sorted(tasks()):
        design = task_design(task_name)
        if not backend_names("fem", design):
            continue
        backend = load_backend(DEFAULT_BACKENDS["fem"], "fem")
        if getattr(backend, "supports_inverse", lambda design: False)(design):
            ids[f"{load_task(task_name).robot}-Transfer-v0"] = task_name
    return ids


def _id_entries() -> dict[str, tuple[str, str]]:
    """Every registered ID mapped to (task name, fidelity or ``"transfer"``)."""
    return {**env_ids(), **{id_: (task, "transfer") for id_, task in transfer_ids().items()}}


def check_id_keywords(env_id: str, kwargs: dict[str, Any]) -> None:
    """Refuse ``task=`` or ``fidelity=`` among the ``gym.make`` keywords of a registered
    ID: the ID fixes both, and one ID must not silently build another's env.

    Raises:
        ValueError: naming the keyword, what the ID fixes and the ID to make instead.
    """
    key = next((k for k in ("task", "fidelity") if k in kwargs), None)
    if key is None:
        return
    entries = _id_entries()
    fixed = dict(zip(("task", "fidelity"), entries[env_id], strict=True))
    value = kwargs[key]
    message = f"{env_id} already fixes {key} ({fixed[key]!r}); got {key}={value!r}"
    wanted = tuple({**fixed, key: value}.values())
    if wanted == entries[env_id]:
        raise ValueError(f"{message}: drop the keyword")
    other = next((id_ for id_, entry in entries.items() if entry == wanted), None)
    if other is not None:
        raise ValueError(f"{message}: use gym.make({other!r}) instead")
    message = f"{message}: make the ID you want, one of {sorted(entries)}"
    if not isinstance(value, str):
        message += " (or SoftRobotEnv(task, fidelity) for a Task instance)"
    raise ValueError(message)


def make_transfer_env(env_id: str, **kwargs: Any) -> gym.Env:
    """Entry point of the transfer IDs: the TransferEnv of the ID's task, as an instance of
    the ID's subclass documented with the task's docstring (:func:`~.env.id_class`)."""
    check_id_keywords(env_id, kwargs)
    # They import the env module, which imports this one.
    from softproxy_bench.env import id_class
    from softproxy_bench.transfer import TransferEnv

    backend = kwargs.get("backend")
    env_cls = id_class(TransferEnv, env_id, backend if isinstance(backend, str) else None)
    return env_cls(transfer_ids()[env_id], **kwargs)


def register_envs() -> None:
    """Register (or re-register) every ID with Gymnasium."""
    for id_, task_name in transfer_ids().items():
        if id_ in gym.registry:
            del gym.registry[id_]
        gym.register(
            id=id_,
            entry_point="softproxy_bench.registry:make_transfer_env",
            kwargs={"env_id": id_},
            max_episode_steps=load_task(task_name).max_episode_steps,
        )
    for id_, (task_name, _) in env_ids().items():
        task_cls = load_task(task_name)
        if id_ in gym.registry:
            del gym.registry[id_]
        gym.register(
            id=id_,
            entry_point="softproxy_bench.env:RegisteredEnv",
            kwargs={"env_id": id_},
            max_episode_steps=task_cls.max_episode_steps,
        )
