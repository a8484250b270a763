"""The ``softproxy`` command line.

Each command's module registers it with ``add_parser(commands)``, which sets its ``run``:

- :mod:`~softproxy_bench.cli.listing`: ``list``;
- :mod:`~softproxy_bench.cli.rollout`: ``rollout``;
- :mod:`~softproxy_bench.cli.train`: ``train``;
- :mod:`~softproxy_bench.cli.evaluate`: ``evaluate``;
- :mod:`~softproxy_bench.cli.calibrate`: ``calibrate``;
- :mod:`~softproxy_bench.cli.transfer`: ``transfer``;
- :mod:`~softproxy_bench.cli.demo`: ``demo``;
- :mod:`~softproxy_bench.cli.bench`: ``bench`` and ``leaderboard``;

on what :mod:`~softproxy_bench.cli.policies` (policy files, cards, shipped policies) and
:mod:`~softproxy_bench.cli.common` (the error type, look-ups, argument types) share.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version

import gymnasium as gym

from softproxy_bench import evaluation, registry
from softproxy_bench.cli import (
    bench,
    calibrate,
    demo,
    evaluate,
    listing,
    rollout,
    train,
    transfer,
)
from softproxy_bench.cli.common import BadInput

__all__ = ["build_parser", "main"]

#: The distribution whose version ``--version`` prints (pyproject.toml's project name).
DISTRIBUTION = "softproxy-bench"

#: The command modules, in the order ``--help`` lists their commands.
COMMANDS = (listing, rollout, train, evaluate, calibrate, transfer, demo, bench)


def _version() -> str:
    """The installed distribution's version (a source tree run without installing has none)."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The ``softproxy`` parser: ``--version`` and every command's subparser."""
    parser = argparse.ArgumentParser(
        prog="softproxy",
        description="Soft-robot proxies and FEM models as Gymnasium environments.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    commands = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command in ``argv`` (default: the process's); its exit status, 2 for bad
    input (printed as one line)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (
        BadInput,
        registry.BackendNotFound,
        KeyError,
        gym.error.Error,
        evaluation.IncompatiblePolicy,
    ) as err:
        # As parser.error does (its usage line left out); a KeyError's str() is quoted.
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"{parser.prog} {args.command}: error: {message}", file=sys.stderr)
        return 2
