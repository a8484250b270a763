"""The ``softproxy`` command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import reprlib
import sys
import time
import typing
import zipfile
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from softproxy_bench import evaluation, registry
from softproxy_bench.design import RobotDesign
from softproxy_bench.simulation import Fidelity

__all__ = ["main"]

#: Where ``calibrate`` writes unless told (relative to the working directory): a fit must
#: not replace the installed package's record unless asked to (``--ship``).
CALIBRATION_OUT = Path("calibration")

#: The distribution whose version ``--version`` prints (pyproject.toml's project name).
DISTRIBUTION = "softproxy-bench"


class _BadInput(Exception):
    """Bad input on the command line: ``main`` prints it as one line, exit status 2."""


def _env_entry(env_id: str) -> tuple[str, Fidelity]:
    """(task name, fidelity) of an environment ID; refuses a transfer ID or an unknown one."""
    ids = registry.env_ids()
    if env_id in ids:
        return ids[env_id]
    if env_id in registry.transfer_ids():
        raise _BadInput(f"{env_id} is a transfer ID: run it with `softproxy transfer {env_id}`")
    raise _BadInput(f"unknown environment ID {env_id!r}; use one of {sorted(ids)} (softproxy list)")


def _transfer_id(task_name: str) -> str | None:
    """The task's transfer ID, if it has one."""
    return next((id_ for id_, task in registry.transfer_ids().items() if task == task_name), None)


def _check_backend(backend: str | None, fidelity: Fidelity, design: RobotDesign, what: str) -> None:
    """Refuse a ``--backend`` that is not an installed backend of the fidelity that builds
    the design (before an env or a reference is built)."""
    names = registry.backend_names(fidelity, design)
    if backend is not None and backend not in names:
        raise _BadInput(
            f"--backend {backend!r} cannot run {what}; installed {fidelity} backends that "
            f"can: {names}"
        )


def _agent(name: str) -> Any:
    """The installed agent ``--agent NAME``."""
    plugins = registry.agents()
    if name not in plugins:
        raise _BadInput(f"--agent {name!r} is not installed; use one of {sorted(plugins)}")
    return plugins[name].loaded


#: What a fix names: a policy file, and what mends its card.
_POLICY_FILE = "a policy file (.npz with its .json card)"
_CARD_FIX = "restore the .json card that training wrote beside the .npz"


def _archive_kind(path: Path) -> str | None:
    """What a zip archive is, by its member names alone; None for an ``.npz`` of arrays."""
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
    if "_stable_baselines3_version" in names or "policy.pth" in names:
        return "a Stable-Baselines3 checkpoint"
    if any(name.endswith("data.pkl") for name in names):
        return "a PyTorch checkpoint (such as rsl-rl's model_*.pt)"
    if names and all(name.endswith(".npy") for name in names):
        return None
    return "a zip archive without a policy's arrays"


def _file_kind(path: Path) -> str | None:
    """What ``path`` looks like when it is no policy ``.npz``, else None. Only its first
    bytes and a zip's member names are read: a pickle is never loaded, it can run code."""
    if zipfile.is_zipfile(path):
        return _archive_kind(path)
    with path.open("rb") as f:
        head = f.read(64)
    if not head:
        return "an empty file"
    if head.startswith(b"\x80"):  # the PROTO opcode every pickle of protocol 2+ starts with
        return "a pickle (such as vecnormalize.pkl; never loaded: it can run code)"
    if head.lstrip().startswith((b"{", b"[")):
        return "JSON text (a card goes beside its .npz, of the same name)"
    return "data of no known kind"


def _exported_beside(path: Path) -> str:
    """``, e.g. RUN/policy.npz`` when training exported one beside a checkpoint (in its run
    folder or the one above, SB3's checkpoints/), else nothing."""
    for candidate in (path.parent / "policy.npz", path.parent.parent / "policy.npz"):
        if candidate.is_file():
            return f", e.g. {candidate}"
    return ""


def _type_name(hint: Any) -> str:
    """``int``, ``list[int]``: a card field's type as written."""
    return hint.__name__ if typing.get_origin(hint) is None else str(hint).replace("typing.", "")


def _fits(value: Any, hint: Any) -> bool:
    """Whether a JSON value has a card field's type (an int is a float, a bool no number)."""
    if isinstance(value, bool):
        return hint is bool
    if hint is float:
        return isinstance(value, (int, float))
    origin = typing.get_origin(hint) or hint
    if not isinstance(value, origin):
        return False
    return origin is not list or all(_fits(v, typing.get_args(hint)[0]) for v in value)


def _card_problem(data: Any) -> str | None:
    """What is wrong with a card's JSON: not an object, missing or mistyped fields."""
    if not isinstance(data, dict):
        return f"is not a JSON object but {type(data).__name__}"
    fields = dataclasses.fields(evaluation.PolicyCard)
    no_default = dataclasses.MISSING
    missing = [
        f.name
        for f in fields
        if f.default is no_default and f.default_factory is no_default and f.name not in data
    ]
    if missing:
        return f"lacks {', '.join(missing)}"
    hints = typing.get_type_hints(evaluation.PolicyCard)
    wrong = [
        f"{f.name}={reprlib.repr(data[f.name])} (want {_type_name(hints[f.name])})"
        for f in fields
        if f.name in data and not _fits(data[f.name], hints[f.name])
    ]
    return f"has mistyped {', '.join(wrong)}" if wrong else None


def _checked_card(path: str, file: Path) -> evaluation.PolicyCard:
    """The card of policy file ``file`` (``--policy path``), refused in one line if
    missing or malformed."""
    card = evaluation.card_path(file)
    if not card.is_file():
        raise _BadInput(f"--policy {path} has no card {card}; {_CARD_FIX}")
    try:
        data = json.loads(card.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        message = f"--policy {path}: its card {card} is no valid JSON ({err}); {_CARD_FIX}"
        raise _BadInput(message) from None
    problem = _card_problem(data)
    if problem is not None:
        raise _BadInput(f"--policy {path}: its card {card} {problem}; {_CARD_FIX}")
    return evaluation.PolicyCard.load(file)


def _policy_file(path: str, others: str, baseline_fix: str) -> tuple[Any, str, str]:
    """``--policy FILE``: the learner its card names, the name for the output and the
    policy file (a card stands for the ``.npz`` beside it). Refused in one line naming the
    file and the fix, before any env is built: no such file, a checkpoint, a pickle or
    anything else that is no ``.npz``, a missing or malformed card, a card naming an agent
    that is not installed or one that reads no file (``baseline_fix``, with ``{agent}``).
    ``others``: the command's other ``--policy`` choices, for the fix."""
    file = Path(path)
    if not file.is_file():
        raise _BadInput(f"--policy {path}: no such file; use {others}{_POLICY_FILE}")
    if file.suffix == ".json":  # its card: the policy file is beside it
        file = file.with_suffix(".npz")
        if not file.is_file():
            raise _BadInput(
                f"--policy {path} is a card without its policy file {file}; pass the .npz "
                "policy that training exported beside its card"
            )
    kind = _file_kind(file)
    if kind is not None:
        named = f"--policy {path}" if file == Path(path) else f"--policy {path}: {file}"
        raise _BadInput(
            f"{named} is not a policy file but {kind}; pass the .npz policy that training "
            f"exported (with its .json card){_exported_beside(file)}"
        )
    card = _checked_card(path, file)
    plugin = registry.agents().get(card.agent)
    named = f"--policy {path}: its card names the agent {card.agent!r}"
    if plugin is None:
        raise _BadInput(f"{named}, which is not installed; installed: {sorted(registry.agents())}")
    if not getattr(plugin.loaded, "trainable", False):
        fix = baseline_fix.format(agent=card.agent)
        raise _BadInput(f"{named}, a baseline that reads no policy file; {fix}")
    return plugin.loaded, f"{card.agent} ({file})", str(file)


def _policy(agent: Any, env: gym.Env, seed: int, path: str | None) -> Any:
    """``agent.policy``; a policy file whose contents make no policy (arrays, network) is
    refused in one line (IncompatiblePolicy goes on: evaluate adds to it)."""
    try:
        return agent.policy(env, seed=seed, path=path)
    except evaluation.IncompatiblePolicy:
        raise
    except (KeyError, ValueError) as err:
        if path is None:
            raise
        raise _BadInput(
            f"--policy {path} does not load ({type(err).__name__}: {err}); pass the .npz "
            "policy that training exported, with its .json card"
        ) from None


def _shipped_agent(env_id: str) -> tuple[Any, str] | None:
    """The agent that ships a policy for the ID, and its name, if one does."""
    for name, plugin in sorted(registry.agents().items()):
        shipped = getattr(plugin.loaded, "shipped", None)
        if shipped is not None and env_id in shipped():
            return plugin.loaded, name
    return None


def _version() -> str:
    """The installed distribution's version (a source tree run without installing has none)."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown (not installed)"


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


def _significant(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits in fixed point: a FEM's real-time factor
    (~0.01) must not print as 0.0, nor a fast proxy's (~1000) as 1e+03."""
    if not (math.isfinite(value) and value > 0):
        return f"{value:.{digits}g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(value)))
    return f"{value:.{decimals}f}"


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
        return _agent("random"), "random", None
    return _policy_source(args, args.env_id)


def _env_kwargs(
    backend: str | None, fidelity: Fidelity, agent: Any, name: str
) -> tuple[dict[str, Any], str]:
    """``gym.make`` keywords for the agent's env, and its name for the output."""
    kwargs: dict[str, Any] = {"backend": backend} if backend else {}
    if fidelity == "fem" and getattr(agent, "proxy_layout", False):
        # A heuristic in the proxy's action layout drives the FEM's actuators through the
        # task's configuration command (open loop), as the FEM env offers.
        kwargs["command"] = "configuration"
        name = f"{name} (configuration command)"
    return kwargs, name


def _fem_twin_id(task_name: str, fidelity: Fidelity, env_id: str) -> str:
    """``rollout --with-fem``: the FEM ID that replays a proxy ID's actions."""
    if fidelity != "proxy":
        raise _BadInput(
            f"--with-fem replays a proxy ID's actions on its FEM, and {env_id} is a FEM ID: "
            f"give {registry.env_id(task_name, 'proxy')}"
        )
    fem_id = registry.env_id(task_name, "fem")
    if fem_id not in registry.env_ids():
        raise _BadInput(f"--with-fem: the {task_name} task has no FEM ID (softproxy list)")
    return fem_id


def _recording(recorder: Any, path: str, rate: float | None, dt: float) -> str:
    """The ``recording`` line: the file, its frames per prefix and their rate."""
    from softproxy_bench.viz import frame_interval

    hz = 1.0 / (frame_interval(dt, rate) * dt)
    frames = ", ".join(f"{n} frames of {prefix}/" for prefix, n in recorder.frames.items())
    return f"{path} ({frames} at {_significant(hz)} Hz of sim_time)"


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


def _cmd_rollout(args: argparse.Namespace) -> int:
    task_name, fidelity = _env_entry(args.env_id)
    _check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
    fem_id = _fem_twin_id(task_name, fidelity, args.env_id) if args.with_fem else None
    agent, name, path = _rollout_source(args)
    kwargs, name = _env_kwargs(args.backend, fidelity, agent, name)
    env = gym.make(args.env_id, **kwargs)
    if agent is None:
        policy = _ZeroPolicy(env.action_space)
    else:
        policy = _policy(agent, env, args.seed, path)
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
    print(f"RTF        {_significant(sim_time / wall)}  (simulated / wall time, {timed})")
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
        print(f"recording  {_recording(recorder, args.rrd, args.rrd_rate, dt)}")
    return 0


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
    transfer_id = _transfer_id(task_name)
    if transfer_id is not None:
        message += f", then run it on the FEM with `softproxy transfer {transfer_id} --policy PATH`"
    return message


def _cmd_train(args: argparse.Namespace) -> int:
    task_name, fidelity = _env_entry(args.env_id)
    if fidelity == "fem":
        raise _BadInput(_fem_training_refusal(args.env_id, task_name))
    agent = _agent(args.agent)
    if not getattr(agent, "trainable", False):
        learners = sorted(
            n for n, p in registry.agents().items() if getattr(p.loaded, "trainable", False)
        )
        raise _BadInput(f"--agent {args.agent!r} does not learn; use one of {learners}")
    _check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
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


def _policy_source(args: argparse.Namespace, env_id: str) -> tuple[Any, str, str | None]:
    """The agent giving the policy to evaluate, its name for the table and its policy
    file: --policy PATH (its card names the agent), --agent NAME, or the strategy shipped
    for the ID. Checked before any env is built."""
    if args.policy:
        return _policy_file(args.policy, "", "use --agent {agent}")
    if args.agent:
        agent = _agent(args.agent)
        shipped = getattr(agent, "shipped", None)
        if shipped is not None and env_id not in shipped():
            raise _BadInput(
                f"--agent {args.agent} ships no policy for {env_id}; give one it trained "
                "with --policy PATH, or use --agent scripted or random"
            )
        return agent, args.agent, None
    found = _shipped_agent(env_id)
    if found is None:
        raise _BadInput(
            f"no shipped policy for {env_id}; use --agent NAME (scripted, random) or --policy PATH"
        )
    return found[0], f"{found[1]} (shipped)", None


def _bounded(kind: type, low: float, strict: bool) -> Callable[[str], Any]:
    """An argparse type: a finite ``kind`` above ``low`` (or at it, unless ``strict``);
    argparse names the argument in its error."""
    relation = ">" if strict else ">="
    name = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = None
        inside = value is not None and np.isfinite(value)
        if not (inside and (value > low if strict else value >= low)):
            raise argparse.ArgumentTypeError(f"must be {name} {relation} {low:g}, got {text!r}")
        return value

    return parse


_positive_int = _bounded(int, 1, strict=False)
_nonnegative_float = _bounded(float, 0, strict=False)
_positive_float = _bounded(float, 0, strict=True)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    task_name, fidelity = _env_entry(args.env_id)
    _check_backend(args.backend, fidelity, registry.task_design(task_name), args.env_id)
    agent, name, path = _policy_source(args, args.env_id)
    kwargs, name = _env_kwargs(args.backend, fidelity, agent, name)
    env = gym.make(args.env_id, **kwargs)
    recorder = None
    try:
        policy = _policy(agent, env, args.seed, path)
        if args.rrd:  # after the policy's checks: a refused policy leaves no empty file
            from softproxy_bench.viz import RecordEpisode, Recorder

            recorder = Recorder(args.rrd)
            env = RecordEpisode(env, recorder, rate=args.rrd_rate)
        result = evaluation.evaluate(env, policy, args.episodes, args.seed, name=name)
    except evaluation.IncompatiblePolicy as err:
        transfer_id = _transfer_id(task_name)
        if fidelity != "fem" or transfer_id is None:
            raise
        raise _BadInput(
            f"{err}; run a proxy policy on the FEM with `softproxy transfer {transfer_id} "
            f"--policy {path}`"
        ) from None
    finally:
        env.close()
        if recorder:
            recorder.close()
    print(evaluation.markdown_table([result]))
    if recorder:
        dt = env.unwrapped.simulation.dt
        line = _recording(recorder, args.rrd, args.rrd_rate, dt)
        print(f"recording  {line} (the first episode, seed {args.seed})")
    return 0


def _transfer_logger(recorder, rate: float | None) -> tuple[Any, ExitStack]:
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


def _transfer_policy_source(policy: str, proxy_id: str) -> tuple[Any, str, str | None]:
    """``transfer --policy``: the agent, its name and its policy file (None for shipped
    or scripted), checked before any env is built."""
    if policy == "scripted":
        return _agent("scripted"), "scripted", None
    if policy == "shipped":
        found = _shipped_agent(proxy_id)
        if found is None:
            raise _BadInput(
                f"--policy shipped: no shipped policy for {proxy_id}; use --policy scripted "
                "or a policy file"
            )
        return found[0], f"{found[1]} (shipped)", None
    return _policy_file(policy, "shipped, scripted or ", "use --policy scripted")


def _cmd_transfer(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from softproxy_bench import transfer

    task = registry.transfer_ids().get(args.env_id)
    if task is None:
        known = sorted(registry.transfer_ids())
        hint = (
            f" ({args.env_id} is an environment ID: softproxy evaluate or rollout)"
            if args.env_id in registry.env_ids()
            else ""
        )
        raise _BadInput(f"unknown transfer ID {args.env_id!r}; use one of {known}{hint}")
    proxy_id = registry.env_id(task, "proxy")
    agent, name, path = _transfer_policy_source(args.policy, proxy_id)
    proxy = gym.make(proxy_id)
    try:
        policy = _policy(agent, proxy, args.seed, path)
    finally:
        proxy.close()
    task_cls = registry.load_task(task)
    key, length = task_cls.outcome_key, task_cls.characteristic_length
    kp = task_cls.transfer_gain if args.kp is None else args.kp
    realign = task_cls.transfer_realign_every if args.realign_every is None else args.realign_every
    recorder = logger = None
    recording = ExitStack()
    if args.rrd:
        from softproxy_bench.viz import Recorder

        recorder = Recorder(args.rrd)
        logger, recording = _transfer_logger(recorder, args.rrd_rate)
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


def _calibration_task(robot: str) -> Any:
    """The task instance of ``calibrate ROBOT`` (a robot or a task name)."""
    plugins = registry.tasks()
    by_robot = {plugin.loaded.robot.lower(): name for name, plugin in plugins.items()}
    name = by_robot.get(robot.lower(), robot.lower())
    if name not in plugins:
        robots = sorted(plugin.loaded.robot for plugin in plugins.values())
        raise _BadInput(
            f"unknown robot {robot!r}; use one of {robots} (or a task: {sorted(plugins)})"
        )
    return registry.load_task(name)()


def _record_path(task: Any, backend: str, out: Path | None) -> Path:
    """Where ``calibration.write`` puts the record: the shipped place or under ``out``."""
    return task.params_file(backend) if out is None else out / f"{task.robot}-{backend}.json"


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from softproxy_bench import calibration

    task = _calibration_task(args.robot)
    # Checked before the FEM reference, which takes minutes: calibration fits a proxy.
    what = f"the {task.robot} (calibration fits a proxy to the FEM)"
    _check_backend(args.backend, "proxy", task.design, what)
    if not getattr(task, "calibration_groups", None):
        raise _BadInput(f"the {task.robot} task defines no calibration_groups to fit")
    out = None if args.ship else Path(args.out or CALIBRATION_OUT)
    if args.revalidate:
        shipped = task.params_file(args.backend)
        if not shipped.is_file():
            raise _BadInput(
                f"--revalidate: the {task.robot} ships no {args.backend} record ({shipped}); "
                "calibrate one first"
            )
        result = calibration.revalidate(task, args.backend, args.revalidate, out, args.dt)
        print(result.report())
        print(f"note: {result.note}")
        print(f"parameters {_record_path(task, args.backend, out)}")
        return 0
    for flag, given, held_out in (
        ("--reference", args.reference, False),
        ("--validation", args.validation, True),
    ):
        if given and not Path(given).is_file():
            raise _BadInput(
                f"{flag} {given}: no such file; give a stored reference (.npz), "
                f"e.g. {calibration.reference_file(task, held_out=held_out)}"
            )
    fem_options = {"resolution": args.fem_resolution} if args.fem_resolution else {}
    begin = time.perf_counter()
    references = []
    for given, held_out, what in (
        (args.reference, False, "calibration"),
        (args.validation, True, "held-out"),
    ):
        if given:
            print(f"{what} trajectory {given}", flush=True)
            references.append(calibration.load_reference(given))
        else:
            print(
                f"FEM {what} trajectory of {task.robot} (computed once, then cached) ...",
                flush=True,
            )
            references.append(calibration.fem_reference(task, args.dt, fem_options, True, held_out))
    reference, validation = references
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
        validation=validation,
    )
    result.reference_time = reference_time
    path = calibration.write(result, task, out, reference, validation)
    print(result.report())
    print(f"parameters {path}")
    print(f"plot       {path.with_suffix('.png')}")
    print(f"references {path.parent / result.reference}, {result.validation_reference}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from softproxy_bench.bench import demo

    result = demo.run_demo(args.robot, args.out, args.steps, args.seed)
    shortened = (
        "the full episode"
        if result.steps >= result.full_steps
        else f"of the full episode's {result.full_steps}: --steps {result.full_steps} plays it all"
    )
    print(
        f"\n{result.robot}: {result.agent}'s shipped policy, reset seed {args.seed}, at most "
        f"{result.steps} env steps ({shortened})\n"
    )
    print(demo.demo_table(result))
    fem = result.fem
    print(
        f"\ngap        |FEM − proxy| {result.gap:.1%} of the robot's length; tracking error "
        f"{fem['tracking_error'] * 1e3:.2f} mm (FEM's skeleton to the proxy's, mean over steps)"
    )
    if fem["diverged"]:
        print(f"diverged   {fem['diverged_reason']} (FEM)")
    print("wall times: the proxy's unrecorded, the FEM's with its QPs and its recording")
    print(f"recording  {result.recording} (proxy/ and fem/ side by side on one sim_time)")
    print(f"open it    rerun {result.recording}")
    return 0


def _suite(given: str) -> Any:
    """``bench --suite``: a named suite or a suite's JSON file."""
    from softproxy_bench.bench import SUITES, Suite

    if given in SUITES:
        return SUITES[given]
    path = Path(given)
    if not path.is_file():
        raise _BadInput(f"--suite {given}: no such suite or file; use one of {sorted(SUITES)}")
    try:
        return Suite.from_dict(json.loads(path.read_text()))
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise _BadInput(
            f"--suite {given} is no suite file ({type(err).__name__}: {err}); write one "
            "as Suite.as_dict() does"
        ) from None


def _cmd_bench(args: argparse.Namespace) -> int:
    from softproxy_bench.bench import ExecutorUnavailable, leaderboard, run_suite, store

    suite = _suite(args.suite)
    out = Path(args.out or f"out/bench/{suite.name}")
    if args.address is not None and args.executor != "ray":
        raise _BadInput("--address joins a Ray cluster: give it with --executor ray")
    try:
        result = run_suite(
            suite, out, args.workers, args.executor, not args.no_progress, args.address
        )
    except ExecutorUnavailable as err:
        raise _BadInput(str(err)) from None
    print(
        f"suite {suite.name}: {len(result.done)} runs done, {len(result.skipped)} already "
        f"finished, {len(result.failed)} failed; records in {out / 'runs'}"
    )
    for run_id, error in result.failed.items():
        print(f"failed     {run_id}: {error}", file=sys.stderr)
    ran = {config.run_id for config in suite.units()}  # not another suite's in the folder
    records = [r for r in store.read_records(out)[0] if r["run_id"] in ran]
    if records:
        md, png = leaderboard.write(records, out)
        print(f"leaderboard {md}" + ("" if png is None else f", plot {png}"))
    return 1 if result.failed else 0


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from softproxy_bench.bench import leaderboard, store

    folder = Path(args.dir)
    if not folder.is_dir():
        raise _BadInput(f"{args.dir}: no such folder; give the --out of a softproxy bench run")
    records, problems = store.read_records(folder)
    for problem in problems:
        print(f"left out    {problem}", file=sys.stderr)
    if not records:
        raise _BadInput(
            f"{args.dir} holds no finished run records (runs/*.json); run `softproxy bench "
            f"--out {args.dir}` first"
        )
    md, png = leaderboard.write(records, args.out or folder)
    print(leaderboard.markdown(records))
    print(f"leaderboard {md}" + ("" if png is None else f", plot {png}"))
    return 0


def _recording_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--rrd FILE`` and ``--rrd-rate HZ`` of rollout, evaluate and transfer."""
    parser.add_argument("--rrd", default=None, metavar="FILE", help=what)
    parser.add_argument(
        "--rrd-rate",
        type=_positive_float,
        default=None,
        metavar="HZ",
        help="frames per second of sim time (default: every physics step, 1/dt = 100 Hz)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softproxy",
        description="Soft-robot proxies and FEM models as Gymnasium environments.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    commands = parser.add_subparsers(dest="command", required=True)
    listing = commands.add_parser(
        "list", help="list environment IDs, backends, tasks, agents and shipped policies"
    )
    listing.set_defaults(func=_cmd_list)
    rollout = commands.add_parser(
        "rollout",
        help="run one episode of a policy (random by default); print return, success and "
        "RTF; optionally record it (--rrd)",
    )
    rollout.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    rollout.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    rollout.add_argument(
        "--steps", type=_positive_int, default=20, help="at most this many env steps (default 20)"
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
    _recording_arguments(rollout, "write a Rerun recording of the episode to this file")
    rollout.set_defaults(func=_cmd_rollout)
    train = commands.add_parser(
        "train", help="train an agent (progress bar, TensorBoard logs, policy file + card)"
    )
    train.add_argument("env_id", help="environment ID, e.g. Trunk-Proxy-v0")
    train.add_argument("--agent", default="sb3-ppo", help="trainable agent (sb3-ppo, rsl-ppo)")
    train.add_argument("--backend", default=None, help="backend name (default: the ID's)")
    train.add_argument(
        "--timesteps",
        type=_positive_int,
        default=None,
        help="budget of env steps for the whole run: with sb3-ppo the warm start's teacher "
        "and DAgger episodes and the validations count against it, PPO gets the rest "
        "(default: the task's shipped recipe, unbounded warm start)",
    )
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--n-envs", type=_positive_int, default=None, help="parallel envs (subprocesses)"
    )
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
    _recording_arguments(evaluate, "write a Rerun recording of the first episode to this file")
    evaluate.set_defaults(func=_cmd_evaluate)
    calibrate = commands.add_parser(
        "calibrate",
        help="fit a proxy's parameters to the FEM (optuna); write ./calibration/ (or, with "
        "--ship, the task's shipped record)",
    )
    calibrate.add_argument("robot", help="robot or task name, e.g. Trunk or multigait")
    calibrate.add_argument("--backend", default="mujoco", help="proxy backend (default mujoco)")
    calibrate.add_argument("--trials", type=_positive_int, default=100)
    calibrate.add_argument("--seed", type=int, default=0)
    calibrate.add_argument("--dt", type=float, default=0.01, help="time step of both models, s")
    calibrate.add_argument("--sampler", choices=("gp", "tpe"), default="gp")
    calibrate.add_argument("--fem-resolution", type=int, default=None, help="FEM mesh resolution")
    where = calibrate.add_mutually_exclusive_group()
    where.add_argument(
        "--out",
        default=None,
        help=f"output folder for the record, its plot and reference (default ./{CALIBRATION_OUT}/)",
    )
    where.add_argument(
        "--ship",
        action="store_true",
        help="overwrite the task's shipped record, plot and reference in the installed "
        "package (tasks/params/), which envs load by default",
    )
    calibrate.add_argument(
        "--reference",
        default=None,
        help="fit to a stored reference trajectory (.npz, e.g. the shipped one) instead of "
        "computing the FEM's",
    )
    calibrate.add_argument(
        "--validation",
        default=None,
        help="judge the fit on a stored held-out trajectory (.npz, e.g. the shipped one) "
        "instead of computing the FEM's",
    )
    calibrate.add_argument("--no-progress", action="store_true", help="no progress bar")
    calibrate.add_argument(
        "--revalidate",
        metavar="NOTE",
        default=None,
        help="no fit: restate the shipped record's errors on the current proxy, its "
        "parameters kept, with NOTE saying what changed; written to --out (--ship: over "
        "the shipped record)",
    )
    calibrate.set_defaults(func=_cmd_calibrate)

    transfer = commands.add_parser(
        "transfer", help="run a proxy strategy on the FEM through the inverse QP"
    )
    transfer.add_argument("env_id", help="transfer ID, e.g. Trunk-Transfer-v0")
    transfer.add_argument(
        "--policy", default="shipped", help="shipped, scripted, or a policy file (.npz + card)"
    )
    transfer.add_argument("--episodes", type=_positive_int, default=10)
    transfer.add_argument("--seed", type=int, default=10_000, help="episodes use seed … seed+N-1")
    transfer.add_argument(
        "--kp",
        type=_nonnegative_float,
        default=None,
        help="correction gain Kp (default: the task's)",
    )
    transfer.add_argument(
        "--realign-every", type=_positive_int, default=None, help="env steps (default: the task's)"
    )
    transfer.add_argument("--json", default=None, help="write the episodes' figures here")
    _recording_arguments(transfer, "write a Rerun recording of the first episode to this file")
    transfer.set_defaults(func=_cmd_transfer)

    demo = commands.add_parser(
        "demo",
        help="the main job: a shipped policy on its calibrated proxy, then transferred to "
        "the FEM; a table and a Rerun recording of both",
    )
    demo.add_argument("--robot", default="Trunk", help="Trunk (default) or Multigait")
    demo.add_argument(
        "--out", default="out/demo", help="folder of the recording ROBOT.rrd (default out/demo)"
    )
    demo.add_argument(
        "--steps",
        type=_positive_int,
        default=None,
        help="at most this many env steps per episode (default: the Trunk's full episode, "
        "20; the Multigait's gait cycle, 7 of its 12, to keep it near 3 min)",
    )
    demo.add_argument("--seed", type=int, default=10_000, help="reset seed (the goal)")
    demo.set_defaults(func=_cmd_demo)

    bench = commands.add_parser(
        "bench",
        help="run a benchmark suite (train, evaluate on the proxy, transfer to the FEM); "
        "skips finished runs; writes records and a leaderboard",
    )
    bench.add_argument(
        "--suite", default="smoke", help="smoke (default), paper, or a suite's JSON file"
    )
    bench.add_argument("--out", default=None, help="results folder (default out/bench/SUITE)")
    bench.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="runs at once (processes, or Ray tasks; default 1)",
    )
    bench.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local (default): this machine's processes; ray: Ray tasks",
    )
    bench.add_argument(
        "--address",
        default=None,
        help="with --executor ray: the Ray cluster to join (default: a local Ray of "
        "--workers CPUs started for the run)",
    )
    bench.add_argument("--no-progress", action="store_true", help="no progress bars")
    bench.set_defaults(func=_cmd_bench)

    board = commands.add_parser(
        "leaderboard", help="markdown tables and a plot of a bench results folder"
    )
    board.add_argument("dir", help="the results folder (softproxy bench --out)")
    board.add_argument(
        "--out",
        default=None,
        help="a folder for leaderboard.md and .png, or FILE.md (the PNG beside it); default DIR",
    )
    board.set_defaults(func=_cmd_leaderboard)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (
        _BadInput,
        registry.BackendNotFound,
        KeyError,
        gym.error.Error,
        evaluation.IncompatiblePolicy,
    ) as err:
        # As parser.error does (its usage line left out); a KeyError's str() is quoted.
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"{parser.prog} {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
