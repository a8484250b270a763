"""Run a suite: skip finished runs, redo broken ones, execute the rest locally.

The local executor runs ``workers`` runs at once in a process pool of spawned processes
(a fork would copy the runner's thread pools, torch's and MKL's, without their threads,
which can hang the child); with one worker it runs them in this process. Each run
writes its own record the moment it finishes, so a killed runner loses only the runs
under way. Progress: a bar per stage (runs trained, proxy and transfer episodes played)
and one of finished runs, each with its ETA.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import queue
import sys
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from softproxy_bench import registry
from softproxy_bench.bench import store
from softproxy_bench.bench.episodes import task_name
from softproxy_bench.bench.run import PROGRESS_STAGES, Progress, execute
from softproxy_bench.bench.suite import RunConfig, Suite

__all__ = ["EXECUTORS", "BenchResult", "ExecutorUnavailable", "plan", "run_suite"]

EXECUTORS = ("local", "ray")


class ExecutorUnavailable(Exception):
    """An executor that cannot run here (its package is missing)."""


@dataclass
class BenchResult:
    """What a call of :func:`run_suite` did: run IDs finished now, found finished, failed
    (with the error), and the store's problems it redid."""

    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    problems: list[store.Problem] = field(default_factory=list)


def plan(suite: Suite, out: Path) -> tuple[list[RunConfig], list[RunConfig], list[store.Problem]]:
    """(finished runs, runs to do, problems): a run is finished when its record reads
    back whole with the run's configuration; a problem (a partial or corrupt record, one
    of another configuration) puts its run among those to do."""
    finished, todo = [], []
    problems = [store.Problem(p, "is a partial record") for p in store.stray_temporaries(out)]
    for config in suite.runs():
        path = store.record_path(out, config.run_id)
        found = store.read_record(path, config.as_dict()) if path.exists() else None
        if isinstance(found, store.Problem):
            problems.append(found)
        (finished if isinstance(found, dict) else todo).append(config)
    return finished, todo, problems


def _check_executor(executor: str) -> None:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "ray":
        if importlib.util.find_spec("ray") is None:
            raise ExecutorUnavailable(
                "--executor ray needs the ray package, which is not installed "
                "(pip install 'ray[default]'); or use --executor local"
            )
        raise ExecutorUnavailable("--executor ray is not implemented yet; use --executor local")


def _check_suite(suite: Suite) -> None:
    """Refuse a suite naming a robot or an agent that is not installed, before any run."""
    for robot in suite.robots:
        task_name(robot)
    agents = registry.agents()
    for agent in suite.agents:
        if agent.name not in agents:
            raise KeyError(f"suite {suite.name!r}: no agent {agent.name!r}; have {sorted(agents)}")


def _finish(config: RunConfig, out: Path, progress: Progress) -> None:
    """Execute a run and write its record."""
    record = execute(config, out, progress)
    store.write_record(store.record_path(out, config.run_id), record)


_worker_queue: Any = None


def _init_worker(events: Any) -> None:
    global _worker_queue
    _worker_queue = events


def _work(config: dict[str, Any], out: str) -> None:
    """A pool worker's run; progress goes to the runner through the worker's queue."""

    def report(stage: str, n: int) -> None:
        _worker_queue.put((stage, n))

    _finish(RunConfig.from_dict(config), Path(out), report)


class _Bars:
    """A tqdm bar per progress stage and one of finished runs."""

    def __init__(self, todo: list[RunConfig], skipped: int, enabled: bool) -> None:
        totals = {
            "train": sum(c.agent.timesteps is not None for c in todo),
            "proxy": sum(c.budget.eval_episodes for c in todo),
            "transfer": sum(c.budget.transfer_episodes for c in todo),
        }
        self.runs = tqdm(
            total=len(todo) + skipped,
            initial=skipped,
            desc="runs",
            unit="run",
            position=0,
            disable=not enabled,
            file=sys.stderr,
        )
        shown = [stage for stage, total in totals.items() if total]  # no empty bars
        self.stages = {
            stage: tqdm(
                total=total,
                desc=stage,
                unit=PROGRESS_STAGES[stage],
                position=1 + shown.index(stage) if stage in shown else 0,
                disable=not enabled or stage not in shown,
                file=sys.stderr,
            )
            for stage, total in totals.items()
        }

    def update(self, stage: str, n: int) -> None:
        self.stages[stage].update(n)

    def close(self) -> None:
        for bar in (*self.stages.values(), self.runs):
            bar.close()


def _say(message: str) -> None:
    tqdm.write(message, file=sys.stderr)


def _failure(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def run_suite(
    suite: Suite,
    out: str | Path,
    workers: int = 1,
    executor: str = "local",
    progress: bool = True,
) -> BenchResult:
    """Run every unfinished run of ``suite`` under ``out`` (records in ``out/runs/``).

    Problems in the store are reported on stderr by file name and their runs redone; a
    failing run is reported and left without a record (a rerun tries it again).

    Raises:
        ExecutorUnavailable: ``executor`` cannot run here.
        KeyError: the suite names a robot or an agent that is not installed.
        ValueError: an unknown executor, or fewer than one worker.
    """
    _check_executor(executor)
    _check_suite(suite)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    finished, todo, problems = plan(suite, out)
    result = BenchResult(skipped=[c.run_id for c in finished], problems=problems)
    for problem in problems:
        _say(f"redoing: {problem}")
    for temp in store.stray_temporaries(out):
        temp.unlink()
    if finished:
        _say(f"{len(finished)} of {len(finished) + len(todo)} runs already finished in {out}")
    bars = _Bars(todo, len(finished), progress)
    try:
        if workers == 1:
            for config in todo:
                try:
                    _finish(config, out, bars.update)
                    result.done.append(config.run_id)
                except Exception as err:
                    result.failed[config.run_id] = _failure(err)
                    _say(f"run {config.run_id} failed: {result.failed[config.run_id]}")
                bars.runs.update(1)
        else:
            _pool(todo, out, workers, bars, result)
    finally:
        bars.close()
    return result


def _pool(todo: list[RunConfig], out: Path, workers: int, bars: _Bars, result: BenchResult):
    context = multiprocessing.get_context("spawn")
    events = context.Queue()
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_init_worker, initargs=(events,)
    ) as pool:
        pending: dict[Future, RunConfig] = {
            pool.submit(_work, config.as_dict(), str(out)): config for config in todo
        }
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(events, bars)
            for future in done:
                config = pending.pop(future)
                err = future.exception()
                if err is None:
                    result.done.append(config.run_id)
                else:
                    result.failed[config.run_id] = _failure(err)
                    _say(f"run {config.run_id} failed: {result.failed[config.run_id]}")
                bars.runs.update(1)
        _drain(events, bars)


def _drain(events: Any, bars: _Bars) -> None:
    while True:
        try:
            stage, n = events.get_nowait()
        except queue.Empty:
            return
        bars.update(stage, n)
