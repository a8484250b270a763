"""``softproxy transfer``: a proxy strategy carried out on the FEM through the inverse QP,
episode by episode against the proxy's own, optionally recorded."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import registry
from softproxy_bench.cli.common import (
    BadInput,
    installed_agent,
    nonnegative_float,
    positive_int,
    recording_arguments,
)
from softproxy_bench.cli.policies import load_policy, policy_file, shipped_agent


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``transfer`` and its options."""
    transfer = commands.add_parser(
        "transfer", help="run a proxy strategy on the FEM through the inverse QP"
    )
    transfer.add_argument("env_id", help="transfer ID, e.g. Trunk-Transfer-v0")
    transfer.add_argument(
        "--policy", default="shipped", help="shipped, scripted, or a policy file (.npz + card)"
    )
    transfer.add_argument("--episodes", type=positive_int, default=10)
    transfer.add_argument("--seed", type=int, default=10_000, help="episodes use seed … seed+N-1")
    transfer.add_argument(
        "--kp",
        type=nonnegative_float,
        default=None,
        help="correction gain Kp (default: the task's)",
    )
    transfer.add_argument(
        "--realign-every", type=positive_int, default=None, help="env steps (default: the task's)"
    )
    transfer.add_argument("--json", default=None, help="write the episodes' figures here")
    recording_arguments(transfer, "write a Rerun recording of the first episode to this file")
    transfer.set_defaults(func=run)


def transfer_logger(recorder: Any, rate: float | None) -> tuple[Any, ExitStack]:
    """An ``on_step`` that records a transfer env from its reset on: the proxy under
    ``proxy/`` and the FEM under ``fem/`` (surfaces, skeletons, cube) at every physics step
    or ``rate`` frames per simulated second (:meth:`Recorder.follow`), the goal, and per env
    step the tracking error, the QP's time and status and the FEM's actuation as scalars;
    and the stack whose closing ends the recording."""
    stack = ExitStack()
    following = False

    def log(env: gym.Env, info: dict) -> None:
        nonlocal following
        unwrapped = env.unwrapped
        goal = unwrapped.fem.task.goal_position()
        fem, proxy = unwrapped.fem.simulation, unwrapped.proxy.simulation
        if not following:  # the reset: both models are followed from here on
            following = True
            stack.enter_context(recorder.follow(proxy, "proxy", rate))
            stack.enter_context(recorder.follow(fem, "fem", rate))
        scalars = {"tracking_error": info.get("tracking_error", 0.0)}
        if "qp_status" in info:
            scalars["qp_time"] = unwrapped.qp_time
            scalars["qp_relaxed"] = float(info["qp_status"] != "optimal")
        for k, value in enumerate(info.get("actuation", ())):
            scalars[f"actuation_{k}"] = float(value)
        recorder.log(proxy, "proxy", goal, time=fem.time)
        recorder.log(fem, "fem", goal, scalars, time=fem.time)

    return log, stack


def _transfer_task(env_id: str) -> str:
    """The task of a transfer ID; refuses an unknown one (naming an env ID's commands)."""
    task = registry.transfer_ids().get(env_id)
    if task is None:
        known = sorted(registry.transfer_ids())
        hint = (
            f" ({env_id} is an environment ID: softproxy evaluate or rollout)"
            if env_id in registry.env_ids()
            else ""
        )
        raise BadInput(f"unknown transfer ID {env_id!r}; use one of {known}{hint}")
    return task


def _policy_source(policy: str, proxy_id: str) -> tuple[Any, str, str | None]:
    """``transfer --policy``: the agent, its name and its policy file (None for shipped
    or scripted), checked before any env is built."""
    if policy == "scripted":
        return installed_agent("scripted"), "scripted", None
    if policy == "shipped":
        found = shipped_agent(proxy_id)
        if found is None:
            raise BadInput(
                f"--policy shipped: no shipped policy for {proxy_id}; use --policy scripted "
                "or a policy file"
            )
        return found[0], f"{found[1]} (shipped)", None
    return policy_file(policy, "shipped, scripted or ", "use --policy scripted")


def _episodes(
    args: argparse.Namespace,
    proxy_id: str,
    policy: Any,
    kp: float,
    realign: int,
    logger: Callable[[gym.Env, dict], None] | None,
    recording: ExitStack,
) -> list[dict]:
    """Each seed's proxy episode and FEM episode (the first one logged by ``logger``, within
    ``recording``): the seed, and their figures under ``proxy`` and ``fem``."""
    from tqdm import tqdm

    from softproxy_bench import transfer

    rows = []
    for seed in tqdm(range(args.seed, args.seed + args.episodes), desc=args.env_id, unit="episode"):
        own = transfer.proxy_episode(proxy_id, policy, seed)
        own.pop("actions")
        with recording:  # the first episode only
            fem = transfer.closed_loop_episode(
                args.env_id,
                policy,
                seed,
                on_step=logger if not rows else None,
                kp=kp,
                realign_every=realign,
            )
        rows.append({"seed": seed, "proxy": own, "fem": fem})
    return rows


def _mean_std(values: Any) -> str:
    """``mean ± std`` of the values, NaNs left out."""
    values = np.asarray(values, dtype=float)
    return f"{np.nanmean(values):.3g} ± {np.nanstd(values):.2g}"


def _print_table(rows: list[dict], key: str, length: float) -> None:
    """The episodes' markdown table (outcomes in mm, gaps in % of ``length``), then their
    means and spreads."""
    print(
        f"| seed | FEM success | FEM {key} (mm) | proxy {key} (mm) | gap (% of length) "
        "| tracking error (mm) |"
    )
    print("|---|---|---|---|---|---|")
    gaps = []
    for row in rows:
        fem, own = row["fem"], row["proxy"]
        gap = abs(fem["outcome"] - own["outcome"]) / length
        gaps.append(gap)
        print(
            f"| {row['seed']} | {fem['success']} | {fem['outcome'] * 1e3:.2f} | "
            f"{own['outcome'] * 1e3:.2f} | {gap:.1%} | {fem['tracking_error'] * 1e3:.2f} |"
        )
    print(
        f"\nFEM success {np.mean([r['fem']['success'] for r in rows]):.0%}, proxy success "
        f"{np.mean([r['proxy']['success'] for r in rows]):.0%}; FEM {key} (mm) "
        f"{_mean_std([r['fem']['outcome'] * 1e3 for r in rows])}, proxy "
        f"{_mean_std([r['proxy']['outcome'] * 1e3 for r in rows])}, gap (% of length) "
        f"{_mean_std(np.array(gaps) * 100)}, tracking error (mm) "
        f"{_mean_std([r['fem']['tracking_error'] * 1e3 for r in rows])}"
    )


def run(args: argparse.Namespace) -> int:
    """Run the episodes and print their table."""
    task = _transfer_task(args.env_id)
    proxy_id = registry.env_id(task, "proxy")
    agent, name, path = _policy_source(args.policy, proxy_id)
    proxy = gym.make(proxy_id)
    try:
        policy = load_policy(agent, proxy, args.seed, path)
    finally:
        proxy.close()
    task_cls = registry.load_task(task)
    kp = task_cls.transfer_gain if args.kp is None else args.kp
    realign = task_cls.transfer_realign_every if args.realign_every is None else args.realign_every
    recorder = logger = None
    recording = ExitStack()
    if args.rrd:
        from softproxy_bench.viz import Recorder

        recorder = Recorder(args.rrd)
        logger, recording = transfer_logger(recorder, args.rrd_rate)
    rows = _episodes(args, proxy_id, policy, kp, realign, logger, recording)
    print(f"\n{name} on {args.env_id} (Kp {kp}, realignment every {realign} env steps)\n")
    _print_table(rows, task_cls.outcome_key, task_cls.characteristic_length)
    if recorder:
        recorder.close()
        print(f"recording  {args.rrd} (the first episode: proxy/ and fem/ on one timeline)")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"args": vars(args) | {"func": None}, "episodes": rows}, indent=1)
        )
        print(f"episodes   {args.json}")
    return 0
