"""The ``softproxy`` command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

from softproxy_bench import evaluation, registry

__all__ = ["main"]


def _cmd_list(args: argparse.Namespace) -> int:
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
    return 0


def _cmd_rollout(args: argparse.Namespace) -> int:
    env = gym.make(args.env_id, **({"backend": args.backend} if args.backend else {}))
    sim = env.unwrapped.simulation
    recorder = None
    if args.rrd:
        from softproxy_bench.viz import Recorder

        recorder = Recorder(args.rrd)
    env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    prefix = env.unwrapped.fidelity
    if recorder:
        recorder.log(sim, prefix, env.unwrapped.task.goal_position())
    total, steps, wall = 0.0, 0, 0.0
    for _ in range(args.steps):
        action = (
            np.zeros(env.action_space.shape, np.float32)
            if args.policy == "zero"
            else env.action_space.sample()
        )
        start = time.perf_counter()
        _, reward, terminated, truncated, info = env.step(action)
        wall += time.perf_counter() - start
        total += reward
        steps += 1
        if recorder:
            terms = {k: v for k, v in info.items() if k.startswith("reward_")}
            recorder.log(
                sim, prefix, env.unwrapped.task.goal_position(), {**terms, "reward": reward}
            )
        if terminated or truncated:
            break
    if recorder:
        recorder.close()
    sim_time = steps * env.unwrapped.task.control_dt
    print(f"env        {args.env_id} (backend {env.unwrapped.backend_name})")
    print(f"policy     {args.policy}, seed {args.seed}, {steps} steps, {sim_time:.2f} s simulated")
    print(f"return     {total:.4f}")
    print(f"success    {bool(info.get('is_success', False))}")
    if info.get("diverged"):
        print(f"diverged   {info.get('diverged_reason')}")
    print(f"RTF        {sim_time / wall:.1f}  (simulated / wall time, env.step only)")
    if args.rrd:
        print(f"recording  {args.rrd}")
    env.close()
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    agent = registry.load_agent(args.agent)
    if not getattr(agent, "trainable", False):
        print(f"softproxy: error: agent {args.agent!r} does not learn", file=sys.stderr)
        return 2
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


def _policy_for(args: argparse.Namespace, env: gym.Env) -> tuple[evaluation.Policy, str]:
    """The policy to evaluate: --policy PATH (its card names the agent), --agent NAME, or
    the strategy shipped for the ID."""
    if args.policy:
        card = evaluation.PolicyCard.load(args.policy)
        agent = registry.load_agent(card.agent)
        return agent.policy(env, seed=args.seed, path=args.policy), f"{card.agent} ({args.policy})"
    if args.agent:
        agent = registry.load_agent(args.agent)
        return agent.policy(env, seed=args.seed), args.agent
    for name, plugin in sorted(registry.agents().items()):
        shipped = getattr(plugin.loaded, "shipped", None)
        if shipped is not None and env.spec.id in shipped():
            return plugin.loaded.policy(env, seed=args.seed), f"{name} (shipped)"
    raise registry.AgentNotFound(
        f"no shipped policy for {env.spec.id}; use --policy PATH or --agent NAME"
    )


def _positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (argparse names the argument in its error)."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def _cmd_evaluate(args: argparse.Namespace) -> int:
    env = gym.make(args.env_id, **({"backend": args.backend} if args.backend else {}))
    try:
        policy, name = _policy_for(args, env)
        result = evaluation.evaluate(env, policy, args.episodes, args.seed, name=name)
    except evaluation.IncompatiblePolicy as err:
        print(f"softproxy: error: {err}", file=sys.stderr)
        return 2
    finally:
        env.close()
    print(evaluation.markdown_table([result]))
    return 0


def _transfer_logger(recorder):
    """An ``on_step`` that records a transfer env: the proxy under ``proxy/``, the FEM
    under ``fem/`` (surfaces, skeletons, cube, goal), the tracking error, the QP's time
    and status and the FEM's actuation as scalars, on the FEM's sim time."""

    def log(env: gym.Env, info: dict) -> None:
        unwrapped = env.unwrapped
        goal = unwrapped.fem.task.goal_position()
        fem, proxy = unwrapped.fem.simulation, unwrapped.proxy.simulation
        scalars = {"tracking_error": info.get("tracking_error", 0.0)}
        if "qp_status" in info:
            scalars["qp_time"] = unwrapped.qp_time
            scalars["qp_relaxed"] = float(info["qp_status"] != "optimal")
        for k, value in enumerate(info.get("actuation", ())):
            scalars[f"actuation_{k}"] = float(value)
        recorder.log(proxy, "proxy", goal, time=fem.time)
        recorder.log(fem, "fem", goal, scalars, time=fem.time)

    return log


def _cmd_transfer(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from softproxy_bench import transfer

    task = registry.transfer_ids().get(args.env_id)
    if task is None:
        raise KeyError(
            f"unknown transfer ID {args.env_id!r}; known: {sorted(registry.transfer_ids())}"
        )
    proxy_id = registry.env_id(task, "proxy")
    proxy = gym.make(proxy_id)
    if args.policy in ("shipped", "scripted"):
        args.agent, args.policy = ("scripted" if args.policy == "scripted" else None), None
    else:
        args.agent = None
    policy, name = _policy_for(args, proxy)
    proxy.close()
    task_cls = registry.load_task(task)
    key, length = task_cls.outcome_key, task_cls.characteristic_length
    kp = task_cls.transfer_gain if args.kp is None else args.kp
    realign = task_cls.transfer_realign_every if args.realign_every is None else args.realign_every
    recorder = None
    if args.rrd:
        from softproxy_bench.viz import Recorder

        recorder = Recorder(args.rrd)
    rows = []
    for seed in tqdm(range(args.seed, args.seed + args.episodes), desc=args.env_id, unit="episode"):
        own = transfer.proxy_episode(proxy_id, policy, seed)
        own.pop("actions")
        fem = transfer.closed_loop_episode(
            args.env_id,
            policy,
            seed,
            on_step=_transfer_logger(recorder) if recorder and not rows else None,
            kp=kp,
            realign_every=realign,
        )
        rows.append({"seed": seed, "proxy": own, "fem": fem})
    print(f"\n{name} on {args.env_id} (Kp {kp}, realignment every {realign} env steps)\n")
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

    def mean_std(values) -> str:
        values = np.asarray(values, dtype=float)
        return f"{np.nanmean(values):.3g} ± {np.nanstd(values):.2g}"

    print(
        f"\nFEM success {np.mean([r['fem']['success'] for r in rows]):.0%}, proxy success "
        f"{np.mean([r['proxy']['success'] for r in rows]):.0%}; FEM {key} (mm) "
        f"{mean_std([r['fem']['outcome'] * 1e3 for r in rows])}, proxy "
        f"{mean_std([r['proxy']['outcome'] * 1e3 for r in rows])}, gap (% of length) "
        f"{mean_std(np.array(gaps) * 100)}, tracking error (mm) "
        f"{mean_std([r['fem']['tracking_error'] * 1e3 for r in rows])}"
    )
    if recorder:
        recorder.close()
        print(f"recording  {args.rrd} (the first episode: proxy/ and fem/ on one timeline)")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"args": vars(args) | {"func": None}, "episodes": rows}, indent=1)
        )
        print(f"episodes   {args.json}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from softproxy_bench import calibration

    tasks = {name: plugin for name, plugin in registry.tasks().items()}
    by_robot = {plugin.loaded.robot.lower(): name for name, plugin in tasks.items()}
    name = by_robot.get(args.robot.lower(), args.robot.lower())
    task = registry.load_task(name)()
    if args.revalidate:
        result = calibration.revalidate(task, args.backend, args.revalidate, args.out, args.dt)
        print(result.report())
        print(f"note: {result.note}")
        return 0
    fem_options = {"resolution": args.fem_resolution} if args.fem_resolution else {}
    begin = time.perf_counter()
    if args.reference:
        print(f"reference trajectory {args.reference}", flush=True)
        reference = calibration.load_reference(args.reference)
    else:
        print(f"FEM reference of {task.robot} (computed once, then cached) ...", flush=True)
        reference = calibration.fem_reference(task, args.dt, fem_options)
    reference_time = time.perf_counter() - begin
    result = calibration.calibrate(
        task,
        args.backend,
        trials=args.trials,
        seed=args.seed,
        dt=args.dt,
        reference=reference,
        sampler=args.sampler,
        progress=not args.no_progress,
    )
    result.reference_time = reference_time
    path = calibration.write(result, task, args.out, reference)
    print(result.report())
    print(f"parameters {path}")
    print(f"plot       {path.with_suffix('.png')}")
    print(f"reference  {path.parent / result.reference}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softproxy",
        description="Soft-robot proxies and FEM models as Gymnasium environments.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    listing = commands.add_parser("list", help="list environment IDs, backends and tasks")
    listing.set_defaults(func=_cmd_list)
    rollout = commands.add_parser(
        "rollout", help="run a random or zero policy; print return, success and RTF"
    )
    rollout.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    rollout.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    rollout.add_argument("--steps", type=int, default=20, help="environment steps (default 20)")
    rollout.add_argument("--seed", type=int, default=0, help="reset and action seed")
    rollout.add_argument("--policy", choices=("random", "zero"), default="random")
    rollout.add_argument("--rrd", default=None, help="write a Rerun recording to this file")
    rollout.set_defaults(func=_cmd_rollout)
    train = commands.add_parser(
        "train", help="train an agent (progress bar, TensorBoard logs, policy file + card)"
    )
    train.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    train.add_argument("--agent", default="sb3-ppo", help="trainable agent (sb3-ppo, rsl-ppo)")
    train.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    train.add_argument("--timesteps", type=int, default=None, help="env steps (default: per task)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--n-envs", type=int, default=None, help="parallel envs (subprocesses)")
    train.add_argument("--out", default=None, help="output folder (default runs/ID-AGENT-sSEED)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(func=_cmd_train)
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
        "--episodes", type=_positive_int, default=50, help="episodes, >= 1 (default 50)"
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=10_000,
        help="episodes use seed … seed+N-1 (default 10000, the leaderboards' held-out seeds)",
    )
    evaluate.set_defaults(func=_cmd_evaluate)
    calibrate = commands.add_parser(
        "calibrate", help="fit a proxy's parameters to the FEM (optuna); write tasks/params/"
    )
    calibrate.add_argument("robot", help="robot or task name, e.g. Trunk or multigait")
    calibrate.add_argument("--backend", default="mujoco", help="proxy backend (default mujoco)")
    calibrate.add_argument("--trials", type=int, default=100)
    calibrate.add_argument("--seed", type=int, default=0)
    calibrate.add_argument("--dt", type=float, default=0.01, help="time step of both models, s")
    calibrate.add_argument("--sampler", choices=("gp", "tpe"), default="gp")
    calibrate.add_argument("--fem-resolution", type=int, default=None, help="FEM mesh resolution")
    calibrate.add_argument(
        "--out", default=None, help="output folder (default: the task's shipped params/)"
    )
    calibrate.add_argument(
        "--reference",
        default=None,
        help="fit to a stored reference trajectory (.npz, e.g. the shipped one) instead of "
        "computing the FEM's",
    )
    calibrate.add_argument("--no-progress", action="store_true", help="no progress bar")
    calibrate.add_argument(
        "--revalidate",
        metavar="NOTE",
        default=None,
        help="no fit: restate the shipped record's errors on the current proxy, its "
        "parameters kept, with NOTE saying what changed",
    )
    calibrate.set_defaults(func=_cmd_calibrate)

    transfer = commands.add_parser(
        "transfer", help="run a proxy strategy on the FEM through the inverse QP"
    )
    transfer.add_argument("env_id", help="transfer ID, e.g. Trunk-Transfer-v0")
    transfer.add_argument(
        "--policy", default="shipped", help="shipped, scripted, or a policy file (.npz + card)"
    )
    transfer.add_argument("--episodes", type=int, default=10)
    transfer.add_argument("--seed", type=int, default=10_000, help="episodes use seed … seed+N-1")
    transfer.add_argument(
        "--kp", type=float, default=None, help="correction gain Kp (default: the task's)"
    )
    transfer.add_argument(
        "--realign-every", type=int, default=None, help="env steps (default: the task's)"
    )
    transfer.add_argument("--json", default=None, help="write the episodes' figures here")
    transfer.add_argument("--rrd", default=None, help="Rerun recording of the first episode")
    transfer.set_defaults(func=_cmd_transfer)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (registry.BackendNotFound, KeyError, gym.error.Error) as err:
        print(f"softproxy: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
