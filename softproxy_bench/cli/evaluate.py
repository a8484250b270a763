"""``softproxy evaluate``: success, final outcome and divergences of a policy on seeded
episodes, optionally recording the first."""

from __future__ import annotations

import argparse

import gymnasium as gym

from softproxy_bench import evaluation, registry
from softproxy_bench.cli.common import (
    BadInput,
    check_backend,
    env_entry,
    env_kwargs,
    positive_int,
    recording_arguments,
    recording_line,
    transfer_id,
)
from softproxy_bench.cli.policies import load_policy, policy_source


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``evaluate`` and its options."""
    evaluate = commands.add_parser(
        "evaluate", help="success, final outcome (mean, median) and divergences on seeded episodes"
    )
    evaluate.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    evaluate.add_argument("--policy", default=None, help="policy file (.npz with its .json card)")
    evaluate.add_argument(
        "--agent", default=None, help="agent to evaluate (scripted, random, or a learner's shipped)"
    )
    evaluate.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    evaluate.add_argument(
        "--episodes", type=positive_int, default=50, help="episodes, >= 1 (default 50)"
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=10_000,
        help="episodes use seed … seed+N-1 (default 10000, the leaderboards' held-out seeds)",
    )
    recording_arguments(evaluate, "write a Rerun recording of the first episode to this file")
    evaluate.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate the policy and print its table."""
    task_name, fidelity = env_entry(args.env_id)
    check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
    agent, name, path = policy_source(args, args.env_id)
    kwargs, name = env_kwargs(args.backend, fidelity, agent, name)
    env = gym.make(args.env_id, **kwargs)
    recorder = None
    try:
        policy = load_policy(agent, env, args.seed, path)
        if args.rrd:  # after the policy's checks: a refused policy leaves no empty file
            from softproxy_bench.viz import RecordEpisode, Recorder

            recorder = Recorder(args.rrd)
            env = RecordEpisode(env, recorder, rate=args.rrd_rate)
        result = evaluation.evaluate(env, policy, args.episodes, args.seed, name=name)
    except evaluation.IncompatiblePolicy as err:
        transfer = transfer_id(task_name)
        if fidelity != "fem" or transfer is None:
            raise
        raise BadInput(
            f"{err}; run a proxy policy on the FEM with `softproxy transfer {transfer} "
            f"--policy {path}`"
        ) from None
    finally:
        env.close()
        if recorder:
            recorder.close()
    print(evaluation.markdown_table([result]))
    if recorder:
        dt = env.unwrapped.simulation.dt
        line = recording_line(recorder, args.rrd, args.rrd_rate, dt)
        print(f"recording  {line} (the first episode, seed {args.seed})")
    return 0
