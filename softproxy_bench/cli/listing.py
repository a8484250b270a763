"""``softproxy list``: the installed environment IDs, backends, tasks, agents and shipped
policies."""

from __future__ import annotations

import argparse
from typing import Any

from softproxy_bench import evaluation, registry


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``list``."""
    listing = commands.add_parser(
        "list", help="list environment IDs, backends, tasks, agents and shipped policies"
    )
    listing.set_defaults(func=run)


def _agent_kind(agent: Any) -> str:
    """``learner`` for an agent that trains, ``baseline`` for one that does not."""
    return "learner" if getattr(agent, "trainable", False) else "baseline"


def _shipped_rows() -> list[tuple[str, str, str]]:
    """(env ID, agent, rest of the line) for every policy an installed agent ships, sorted
    by ID then agent; the rest is read from the policy's card."""
    rows = []
    for name, plugin in registry.agents().items():
        shipped = getattr(plugin.loaded, "shipped", None)
        for env_id, path in (shipped() if shipped is not None else {}).items():
            try:
                card = evaluation.PolicyCard.load(path)
                about = f"backend={card.backend:8s} timesteps={card.timesteps:<7d} seed={card.seed}"
            except evaluation.IncompatiblePolicy:  # a third party's file without its card
                about = "(no card)"
            rows.append((env_id, name, f"{about}  {path}"))
    return sorted(rows)


def run(args: argparse.Namespace) -> int:
    """Print what is installed."""
    print("Environments:")
    for id_, (task_name, fidelity) in registry.env_ids().items():
        names = registry.backend_names(fidelity, registry.task_design(task_name))
        default = registry.DEFAULT_BACKENDS[fidelity]
        shown = ", ".join(f"{n} (default)" if n == default else n for n in names)
        print(f"  {id_:24s} task={task_name:10s} backends: {shown}")
    print("Backends:")
    for name, plugin in sorted(registry.backends().items()):
        print(f"  {name:10s} {plugin.fidelity:6s} {plugin.value}  [{plugin.distribution}]")
    print("Tasks:")
    for name, plugin in sorted(registry.tasks().items()):
        print(f"  {name:10s} {plugin.value}  [{plugin.distribution}]")
    print("Agents:")
    for name, plugin in sorted(registry.agents().items()):
        kind = _agent_kind(plugin.loaded)
        print(f"  {name:10s} {kind:8s} {plugin.value}  [{plugin.distribution}]")
    print("Shipped policies (used by evaluate and transfer when no --policy is given):")
    rows = _shipped_rows()
    for env_id, agent, about in rows:
        print(f"  {env_id:24s} agent={agent:10s} {about}")
    if not rows:
        print("  (none)")
    return 0
