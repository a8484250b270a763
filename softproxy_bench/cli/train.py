"""``softproxy train``: train a learner on a proxy ID, writing its policy file and card."""

from __future__ import annotations

import argparse

from softproxy_bench import evaluation, registry
from softproxy_bench.cli.common import (
    BadInput,
    check_backend,
    env_entry,
    installed_agent,
    positive_int,
    transfer_id,
)


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``train`` and its options."""
    train = commands.add_parser(
        "train", help="train an agent (progress bar, TensorBoard logs, policy file + card)"
    )
    train.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    train.add_argument("--agent", default="sb3-ppo", help="trainable agent (sb3-ppo, rsl-ppo)")
    train.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    train.add_argument(
        "--timesteps",
        type=positive_int,
        default=None,
        help="budget of env steps for the whole run: with sb3-ppo the warm start's teacher "
        "and DAgger episodes and the validations count against it, PPO gets the rest "
        "(default: the task's shipped recipe, unbounded warm start)",
    )
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--n-envs", type=positive_int, default=None, help="parallel envs (subprocesses)"
    )
    train.add_argument("--out", default=None, help="output folder (default runs/ID-AGENT-sSEED)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(func=run)


def _fem_training_refusal(env_id: str, task_name: str) -> str:
    """Why ``train`` refuses a FEM ID, and what to run instead."""
    message = (
        f"{env_id} is a FEM ID, and training on the FEM would take days (a second or more "
        "per env step)"
    )
    proxy_id = registry.env_id(task_name, "proxy")
    if proxy_id not in registry.env_ids():
        return f"{message}; train on a proxy ID (softproxy list)"
    message = f"{message}: train on {proxy_id}"
    transfer = transfer_id(task_name)
    if transfer is not None:
        message += f", then run it on the FEM with `softproxy transfer {transfer} --policy PATH`"
    return message


def run(args: argparse.Namespace) -> int:
    """Train the agent and print where its policy and logs are."""
    task_name, fidelity = env_entry(args.env_id)
    if fidelity == "fem":
        raise BadInput(_fem_training_refusal(args.env_id, task_name))
    agent = installed_agent(args.agent)
    if not getattr(agent, "trainable", False):
        learners = sorted(
            n for n, p in registry.agents().items() if getattr(p.loaded, "trainable", False)
        )
        raise BadInput(f"--agent {args.agent!r} does not learn; use one of {learners}")
    check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
    out = args.out or f"runs/{args.env_id}-{args.agent}-s{args.seed}"
    path = agent.train(
        args.env_id,
        out=out,
        timesteps=args.timesteps,
        seed=args.seed,
        n_envs=args.n_envs,
        backend=args.backend,
        progress=not args.no_progress,
    )
    print(f"policy     {path} (card {evaluation.card_path(path)})")
    print(f"logs       {out} (tensorboard --logdir {out})")
    return 0
