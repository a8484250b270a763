"""Run a suite: skip finished runs, redo broken ones, execute the rest locally or on Ray.

The local executor runs ``workers`` runs at once in a process pool of spawned processes
(a fork would copy the runner's thread pools, torch's and MKL's, without their threads,
which can hang the child); with one worker it runs them in this process. The Ray
executor runs them as Ray tasks, ``workers`` at once, on a local Ray started for the
suite or on the cluster at ``address``; a task returns its run's record and the runner
writes it (a cluster's workers may not share the runner's filesystem; a learner's policy
file stays on the worker that trained it). Each record is written the moment its run
finishes, so a killed runner loses only the runs under way. Progress: a bar per stage
(runs trained, proxy and transfer episodes played) and one of finished runs, each with
its ETA.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import multiprocessing
import queue
import sys
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from softproxy_bench import registry
from softproxy_bench.bench import store
from softproxy_bench.bench.episodes import task_name
from softproxy_bench.bench.run import PROGRESS_STAGES, Progress, execute
from softproxy_bench.bench.suite import RunConfig, Suite, Unit, unit_from_dict

__all__ = ["EXECUTORS", "BenchResult", "ExecutorUnavailable", "plan", "run_suite"]

EXECUTORS = ("local", "ray")


class ExecutorUnavailable(Exception):
    """An executor that cannot run here (its package is missing, its cluster unreachable)."""


@dataclass
class BenchResult:
    """What a call of :func:`run_suite` did: run IDs finished now, found finished, failed
    (with the error), and the store's problems it redid."""

    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    problems: list[store.Problem] = field(default_factory=list)


def _same(config: Unit, recorded: dict[str, Any]) -> bool:
    """Whether a record's configuration is ``config``, read with today's defaults (a field
    added since, at its default, changes no run)."""
    try:
        return unit_from_dict(recorded) == config
    except (KeyError, TypeError, ValueError):
        return False


def plan(suite: Suite, out: Path) -> tuple[list[Unit], list[Unit], list[store.Problem]]:
    """(finished runs, runs to do, problems): a run is finished when its record reads
    back whole with the run's configuration; a problem (a partial or corrupt record, one
    of another configuration) puts its run among those to do."""
    finished, todo = [], []
    problems = [store.Problem(p, "is a partial record") for p in store.stray_temporaries(out)]
    for config in suite.units():
        path = store.record_path(out, config.run_id)
        found = store.read_record(path, functools.partial(_same, config)) if path.exists() else None
        if isinstance(found, store.Problem):
            problems.append(found)
        (finished if isinstance(found, dict) else todo).append(config)
    return finished, todo, problems


def _check_executor(executor: str) -> None:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "ray" and importlib.util.find_spec("ray") is None:
        raise ExecutorUnavailable(
            "--executor ray needs the ray package, which is not installed "
            "(pip install 'softproxy-bench[ray]', or '.[ray]' in a checkout); "
            "or use --executor local"
        )


def _check_suite(suite: Suite) -> None:
    """Refuse a suite naming a robot or an agent that is not installed, before any run."""
    for robot in suite.robots:
        task_name(robot)
    agents = registry.agents()
    for agent in suite.agents:
        if agent.name not in agents:
            raise KeyError(f"suite {suite.name!r}: no agent {agent.name!r}; have {sorted(agents)}")


def _finish(config: Unit, out: Path, progress: Progress) -> None:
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

    _finish(unit_from_dict(config), Path(out), report)


class _Bars:
    """A tqdm bar per progress stage and one of finished runs."""

    def __init__(self, todo: list[Unit], skipped: int, enabled: bool) -> None:
        runs = [c for c in todo if isinstance(c, RunConfig)]  # a measurement: one step
        totals = {
            "train": sum(c.agent.timesteps is not None for c in runs),
            "proxy": sum(c.budget.eval_episodes for c in runs),
            "transfer": sum(c.budget.transfer_episodes for c in runs),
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


@contextmanager
def _settling(run_id: str, bars: _Bars, result: BenchResult) -> Iterator[None]:
    """Count the run whose end the body waits for: done, or failed (and reported) if the
    body raises, the other runs going on."""
    try:
        yield
    except Exception as err:
        result.failed[run_id] = _failure(err)
        _say(f"run {run_id} failed: {result.failed[run_id]}")
    else:
        result.done.append(run_id)
    finally:
        bars.runs.update(1)


def run_suite(
    suite: Suite,
    out: str | Path,
    workers: int = 1,
    executor: str = "local",
    progress: bool = True,
    address: str | None = None,
) -> BenchResult:
    """Run every unfinished run of ``suite`` under ``out`` (records in ``out/runs/``).

    Problems in the store are reported on stderr by file name and their runs redone; a
    failing run is reported and left without a record (a rerun tries it again). With
    ``executor="ray"``, ``address`` is the Ray cluster to join; None starts a local Ray
    of ``workers`` CPUs for the suite (and shuts it down after); a Ray this process runs
    already is used as it is.

    Raises:
        ExecutorUnavailable: ``executor`` cannot run here.
        KeyError: the suite names a robot or an agent that is not installed.
        ValueError: an unknown executor, fewer than one worker, or an ``address`` for
            the local executor.
    """
    _check_executor(executor)
    _check_suite(suite)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if address is not None and executor != "ray":
        raise ValueError(f"address is a Ray cluster's, for executor 'ray', not {executor!r}")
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
        if executor == "ray":
            _on_ray(todo, out, workers, address, bars, result)
        elif workers == 1:
            for config in todo:
                with _settling(config.run_id, bars, result):
                    _finish(config, out, bars.update)
        else:
            _pool(todo, out, workers, bars, result)
    finally:
        bars.close()
    return result


def _pool(todo: list[Unit], out: Path, workers: int, bars: _Bars, result: BenchResult):
    context = multiprocessing.get_context("spawn")
    events = context.Queue()
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_init_worker, initargs=(events,)
    ) as pool:
        pending: dict[Future, Unit] = {
            pool.submit(_work, config.as_dict(), str(out)): config for config in todo
        }
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(events, bars)
            for future in done:
                config = pending.pop(future)
                with _settling(config.run_id, bars, result):
                    future.result()
        _drain(events, bars)


def _drain(events: Any, bars: _Bars) -> None:
    while True:
        try:
            stage, n = events.get_nowait()
        except queue.Empty:
            return
        bars.update(stage, n)


def _ray_work(config: dict[str, Any], out: str, events: Any) -> dict[str, Any]:
    """A Ray task's run: its record, unwritten; progress goes to the runner through the
    Ray queue ``events`` (a blocking put: a run's reports arrive before its record)."""

    def report(stage: str, n: int) -> None:
        events.put((stage, n))

    return execute(unit_from_dict(config), Path(out), report)


def _on_ray(
    todo: list[Unit],
    out: Path,
    workers: int,
    address: str | None,
    bars: _Bars,
    result: BenchResult,
) -> None:
    """Run ``todo`` as Ray tasks; a Ray started here is shut down after."""
    if not todo:
        return  # no Ray to start for nothing
    import ray

    started = not ray.is_initialized()
    if started:
        _start_ray(ray, address, workers)
    try:
        _ray_tasks(ray, todo, out, workers, bars, result)
    finally:
        if started:
            ray.shutdown()


def _start_ray(ray: Any, address: str | None, workers: int) -> None:
    """Join the cluster at ``address``, or start a local Ray of ``workers`` CPUs."""
    try:
        ray.init(
            # "local": a Ray of its own, not one that RAY_ADDRESS or a `ray start` names
            address="local" if address is None else address,
            num_cpus=workers if address is None else None,  # a cluster has its own
            include_dashboard=False,
            # A failing run comes back as its task's error; the workers' output would
            # only tear the progress bars.
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
    except ConnectionError as err:
        raise ExecutorUnavailable(f"--executor ray: cannot join {address}: {err}") from None


def _ray_tasks(
    ray: Any, todo: list[Unit], out: Path, workers: int, bars: _Bars, result: BenchResult
) -> None:
    """Keep ``workers`` runs in flight (on a cluster, more CPUs than that may be free) and
    write each one's record as it comes back."""
    from ray.util.queue import Queue

    events = Queue(actor_options={"num_cpus": 0})  # a CPU each goes to the runs
    work = ray.remote(num_cpus=1)(_ray_work)
    waiting = list(reversed(todo))  # popped from the end: in the suite's order
    pending: dict[Any, Unit] = {}
    while waiting or pending:
        while waiting and len(pending) < workers:
            config = waiting.pop()
            pending[work.remote(config.as_dict(), str(out), events)] = config
        done, _ = ray.wait(list(pending), timeout=0.2)
        for stage, n in events.get_nowait_batch(events.qsize()):  # the one reader
            bars.update(stage, n)
        for ref in done:
            config = pending.pop(ref)
            with _settling(config.run_id, bars, result):
                _write_returned(ray, ref, out, config)


def _write_returned(ray: Any, ref: Any, out: Path, config: Unit) -> None:
    """Write the record that a task returned; a run that raised raises its own error."""
    try:
        record = ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        raise err.cause from None
    store.write_record(store.record_path(out, config.run_id), record)
