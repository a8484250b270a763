"""``softproxy rollout``: one episode of a policy, its return, success and real-time
factor, optionally replayed on the FEM and recorded."""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import registry
from softproxy_bench.cli.common import (
    BadInput,
    check_backend,
    env_entry,
    env_kwargs,
    installed_agent,
    positive_int,
    recording_arguments,
    recording_line,
    significant,
)
from softproxy_bench.cli.policies import load_policy, policy_source
from softproxy_bench.simulation import Fidelity


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``rollout`` and its options."""
    rollout = commands.add_parser(
        "rollout",
        help="run one episode of a policy (random by default); print return, success and "
        "RTF; optionally record it (--rrd)",
    )
    rollout.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    rollout.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    rollout.add_argument(
        "--steps", type=positive_int, default=20, help="at most this many env steps (default 20)"
    )
    rollout.add_argument("--seed", type=int, default=0, help="reset and policy seed")
    who = rollout.add_mutually_exclusive_group()
    who.add_argument(
        "--policy",
        default=None,
        help="a policy file (.npz with its .json card), or zero or random (the default)",
    )
    who.add_argument(
        "--agent", default=None, help="agent: scripted, random, or a learner's shipped policy"
    )
    rollout.add_argument(
        "--with-fem",
        action="store_true",
        help="also play the same actions on the task's FEM ID, open loop (command="
        "configuration; about 1 s per Trunk env step), recorded under fem/",
    )
    recording_arguments(rollout, "write a Rerun recording of the episode to this file")
    rollout.set_defaults(func=run)


class _ZeroPolicy:
    """``rollout --policy zero``: zero actions (the rest configuration's command)."""

    name = "zero"

    def __init__(self, action_space: gym.spaces.Box) -> None:
        self.action = np.zeros(action_space.shape, dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action.copy()


def _rollout_source(args: argparse.Namespace) -> tuple[Any, str, str | None]:
    """``rollout``'s policy: --policy zero (no agent: None), --policy random or no choice
    (the random agent), else --policy FILE or --agent NAME resolved as ``evaluate`` does."""
    if args.policy == "zero":
        return None, "zero", None
    if args.policy == "random" or (args.policy is None and args.agent is None):
        return installed_agent("random"), "random", None
    return policy_source(args, args.env_id)


def _fem_twin_id(task_name: str, fidelity: Fidelity, env_id: str) -> str:
    """``rollout --with-fem``: the FEM ID that replays a proxy ID's actions."""
    if fidelity != "proxy":
        raise BadInput(
            f"--with-fem replays a proxy ID's actions on its FEM, and {env_id} is a FEM ID: "
            f"give {registry.env_id(task_name, 'proxy')}"
        )
    fem_id = registry.env_id(task_name, "fem")
    if fem_id not in registry.env_ids():
        raise BadInput(f"--with-fem: the {task_name} task has no FEM ID (softproxy list)")
    return fem_id


def _play(
    env: gym.Env, fem: gym.Env | None, policy: Any, args: argparse.Namespace
) -> tuple[int, float, dict, float, float, dict]:
    """One episode of at most ``args.steps`` env steps from ``args.seed``, the FEM (if
    any) fed the same actions: steps, return, last info, wall time of ``env.step`` (s),
    the FEM's return and last info."""
    obs, _ = env.reset(seed=args.seed)
    if hasattr(policy, "reset"):
        policy.reset(args.seed)
    if fem:
        fem.reset(seed=args.seed)
    total, steps, wall, info = 0.0, 0, 0.0, {}
    fem_total, fem_info, fem_done = 0.0, {}, False
    for _ in range(args.steps):
        action = policy(obs)
        start = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        wall += time.perf_counter() - start
        total += reward
        steps += 1
        if fem and not fem_done:
            _, fem_reward, fem_end, fem_cut, fem_info = fem.step(action)
            fem_total += fem_reward
            fem_done = fem_end or fem_cut
        if terminated or truncated:
            break
    return steps, total, info, wall, fem_total, fem_info


def run(args: argparse.Namespace) -> int:
    """Play the episode and print its figures."""
    task_name, fidelity = env_entry(args.env_id)
    check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
    fem_id = _fem_twin_id(task_name, fidelity, args.env_id) if args.with_fem else None
    agent, name, path = _rollout_source(args)
    kwargs, name = env_kwargs(args.backend, fidelity, agent, name)
    env = gym.make(args.env_id, **kwargs)
    if agent is None:
        policy = _ZeroPolicy(env.action_space)
    else:
        policy = load_policy(agent, env, args.seed, path)
    # The FEM replays the proxy's actions open loop, through its configuration command.
    fem = gym.make(fem_id, command="configuration") if fem_id else None
    recorder = None
    if args.rrd:
        from softproxy_bench.viz import RecordEpisode, Recorder

        recorder = Recorder(args.rrd)
        env = RecordEpisode(env, recorder, rate=args.rrd_rate)
        fem = RecordEpisode(fem, recorder, "fem", args.rrd_rate) if fem else None
    try:
        steps, total, info, wall, fem_total, fem_info = _play(env, fem, policy, args)
    finally:
        env.close()
        if fem:
            fem.close()
        if recorder:
            recorder.close()
    sim_time = steps * env.unwrapped.task.control_dt
    print(f"env        {args.env_id} (backend {env.unwrapped.backend_name})")
    print(f"policy     {name}, seed {args.seed}, {steps} steps, {sim_time:.2f} s simulated")
    print(f"return     {total:.4f}")
    print(f"success    {bool(info.get('is_success', False))}")
    if info.get("diverged"):
        print(f"diverged   {info.get('diverged_reason')}")
    # The taps log inside env.step: a recorded rollout's RTF counts the recording.
    timed = "env.step with its recording" if recorder else "env.step only"
    print(f"RTF        {significant(sim_time / wall)}  (simulated / wall time, {timed})")
    if fem:
        fem_success = bool(fem_info.get("is_success", False))
        print(
            f"FEM        {fem_id}, the same actions open loop: return {fem_total:.4f}, "
            f"success {fem_success}"
        )
        if fem_info.get("diverged"):
            print(f"diverged   {fem_info.get('diverged_reason')} (FEM)")
    if recorder:
        dt = env.unwrapped.simulation.dt
        print(f"recording  {recording_line(recorder, args.rrd, args.rrd_rate, dt)}")
    return 0
