"""Which policy a command runs: policy files and their cards, checked before any env is
built, installed agents and the policies they ship."""

from __future__ import annotations

import argparse
import dataclasses
import json
import reprlib
import typing
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym

from softproxy_bench import evaluation, registry
from softproxy_bench.cli.common import BadInput, installed_agent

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


def card_problem(data: Any) -> str | None:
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
        raise BadInput(f"--policy {path} has no card {card}; {_CARD_FIX}")
    try:
        data = json.loads(card.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        message = f"--policy {path}: its card {card} is no valid JSON ({err}); {_CARD_FIX}"
        raise BadInput(message) from None
    problem = card_problem(data)
    if problem is not None:
        raise BadInput(f"--policy {path}: its card {card} {problem}; {_CARD_FIX}")
    return evaluation.PolicyCard.load(file)


def policy_file(path: str, others: str, baseline_fix: str) -> tuple[Any, str, str]:
    """``--policy FILE``: the learner its card names, the name for the output and the
    policy file (a card stands for the ``.npz`` beside it). Refused in one line naming the
    file and the fix, before any env is built: no such file, a checkpoint, a pickle or
    anything else that is no ``.npz``, a missing or malformed card, a card naming an agent
    that is not installed or one that reads no file (``baseline_fix``, with ``{agent}``).
    ``others``: the command's other ``--policy`` choices, for the fix."""
    file = Path(path)
    if not file.is_file():
        raise BadInput(f"--policy {path}: no such file; use {others}{_POLICY_FILE}")
    if file.suffix == ".json":  # its card: the policy file is beside it
        file = file.with_suffix(".npz")
        if not file.is_file():
            raise BadInput(
                f"--policy {path} is a card without its policy file {file}; pass the .npz "
                "policy that training exported beside its card"
            )
    kind = _file_kind(file)
    if kind is not None:
        named = f"--policy {path}" if file == Path(path) else f"--policy {path}: {file}"
        raise BadInput(
            f"{named} is not a policy file but {kind}; pass the .npz policy that training "
            f"exported (with its .json card){_exported_beside(file)}"
        )
    card = _checked_card(path, file)
    plugin = registry.agents().get(card.agent)
    named = f"--policy {path}: its card names the agent {card.agent!r}"
    if plugin is None:
        raise BadInput(f"{named}, which is not installed; installed: {sorted(registry.agents())}")
    if not getattr(plugin.loaded, "trainable", False):
        fix = baseline_fix.format(agent=card.agent)
        raise BadInput(f"{named}, a baseline that reads no policy file; {fix}")
    return plugin.loaded, f"{card.agent} ({file})", str(file)


def load_policy(agent: Any, env: gym.Env, seed: int, path: str | None) -> Any:
    """``agent.policy``; a policy file whose contents make no policy (arrays, network) is
    refused in one line (IncompatiblePolicy goes on: evaluate adds to it)."""
    try:
        return agent.policy(env, seed=seed, path=path)
    except evaluation.IncompatiblePolicy:
        raise
    except (KeyError, ValueError) as err:
        if path is None:
            raise
        raise BadInput(
            f"--policy {path} does not load ({type(err).__name__}: {err}); pass the .npz "
            "policy that training exported, with its .json card"
        ) from None


def shipped_agent(env_id: str) -> tuple[Any, str] | None:
    """The agent that ships a policy for the ID, and its name, if one does."""
    for name, plugin in sorted(registry.agents().items()):
        shipped = getattr(plugin.loaded, "shipped", None)
        if shipped is not None and env_id in shipped():
            return plugin.loaded, name
    return None


def policy_source(args: argparse.Namespace, env_id: str) -> tuple[Any, str, str | None]:
    """The agent giving the policy to evaluate, its name for the table and its policy
    file: --policy PATH (its card names the agent), --agent NAME, or the strategy shipped
    for the ID. Checked before any env is built."""
    if args.policy:
        return policy_file(args.policy, "", "use --agent {agent}")
    if args.agent:
        agent = installed_agent(args.agent)
        shipped = getattr(agent, "shipped", None)
        if shipped is not None and env_id not in shipped():
            raise BadInput(
                f"--agent {args.agent} ships no policy for {env_id}; give one it trained "
                "with --policy PATH, or use --agent scripted or random"
            )
        return agent, args.agent, None
    found = shipped_agent(env_id)
    if found is None:
        raise BadInput(
            f"no shipped policy for {env_id}; use --agent NAME (scripted, random) or --policy PATH"
        )
    return found[0], f"{found[1]} (shipped)", None
