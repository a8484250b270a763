"""``softproxy bench`` and ``softproxy leaderboard``: run a benchmark suite into a results
folder, and render such a folder's records as tables and a plot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from softproxy_bench.cli.common import BadInput, positive_int


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register ``bench`` and ``leaderboard`` and their options."""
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
        type=positive_int,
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
    bench.set_defaults(func=run)

    board = commands.add_parser(
        "leaderboard", help="markdown tables and a plot of a bench results folder"
    )
    board.add_argument("dir", help="the results folder (softproxy bench --out)")
    board.add_argument(
        "--out",
        default=None,
        help="a folder for leaderboard.md and .png, or FILE.md (the PNG beside it); default DIR",
    )
    board.set_defaults(func=run_leaderboard)


def _suite(given: str) -> Any:
    """``bench --suite``: a named suite or a suite's JSON file."""
    from softproxy_bench.bench import SUITES, Suite

    if given in SUITES:
        return SUITES[given]
    path = Path(given)
    if not path.is_file():
        raise BadInput(f"--suite {given}: no such suite or file; use one of {sorted(SUITES)}")
    try:
        return Suite.from_dict(json.loads(path.read_text()))
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise BadInput(
            f"--suite {given} is no suite file ({type(err).__name__}: {err}); write one "
            "as Suite.as_dict() does"
        ) from None


def run(args: argparse.Namespace) -> int:
    """``bench``: run the suite's unfinished runs, then write its leaderboard; status 1
    if a run failed."""
    from softproxy_bench.bench import ExecutorUnavailable, leaderboard, run_suite, store

    suite = _suite(args.suite)
    out = Path(args.out or f"out/bench/{suite.name}")
    if args.address is not None and args.executor != "ray":
        raise BadInput("--address joins a Ray cluster: give it with --executor ray")
    try:
        result = run_suite(
            suite, out, args.workers, args.executor, not args.no_progress, args.address
        )
    except ExecutorUnavailable as err:
        raise BadInput(str(err)) from None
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


def run_leaderboard(args: argparse.Namespace) -> int:
    """``leaderboard``: write and print the tables of a results folder's records."""
    from softproxy_bench.bench import leaderboard, store

    folder = Path(args.dir)
    if not folder.is_dir():
        raise BadInput(f"{args.dir}: no such folder; give the --out of a softproxy bench run")
    records, problems = store.read_records(folder)
    for problem in problems:
        print(f"left out    {problem}", file=sys.stderr)
    if not records:
        raise BadInput(
            f"{args.dir} holds no finished run records (runs/*.json); run `softproxy bench "
            f"--out {args.dir}` first"
        )
    md, png = leaderboard.write(records, args.out or folder)
    print(leaderboard.markdown(records))
    print(f"leaderboard {md}" + ("" if png is None else f", plot {png}"))
    return 0
